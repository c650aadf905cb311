"""``[train] micro_batch_size``: a batch split into passes gives the whole batch's loss and gradients.

Reference: the same batch, model and weights in one pass (``micro_batch_size = 0``), both through
the training step's own gradient function (``TrainStep.gradients_fn``: all of a step but the
optimizer update, so the loss, the division by the global batch and the accumulation are the
loop's).

Why gradients and not weights after a step: Adam's first update is about lr * sign(g), so a
near-zero gradient's rounding becomes a weight difference of the order of lr, and rounding
differs between summation orders (one pass of 4 vs 4 passes of 1) and between CPU kinds
(oneDNN blocks its sums differently for AVX2 and AVX-512).

The bound is float32 rounding (eps = 2^-23), in units of the largest gradient magnitude G of
the step: a gradient element is a float32 sum over the batch's pixels (B H W = 2^15 at the
finest level of the student's batch here) of products that were themselves rounded through
~30 layers of backward pass.  Summed in another order, such a sum moves by about sqrt(n) eps
(2^7.5 eps) of the magnitudes it adds, times the growth of rounding along the backward chain;
2^11 eps G (2.4e-4 G) bounds that.  Measured on an AMX Xeon: 137 eps G for the teacher and 287 eps G
for the student; with ``ONEDNN_MAX_CPU_ISA=AVX2`` (AVX2 kernels, as on an AVX2-only EPYC) 108 and
240 eps G.  A pass left out or counted twice moves the sum by a whole example's share, tens
of percent of G.
"""
import keras
import numpy as np
import pytest
import tensorflow as tf

from flow2stereo_tf.config import Config
from flow2stereo_tf.errors import ConfigError
from flow2stereo_tf.training.micro_batch import accumulate_micro_batches, micro_batch_size
from flow2stereo_tf.training.optimizer import StaircaseSchedule, make_optimizer
from flow2stereo_tf.training.step import TrainStep

STEP = {"train.seed": 5, "train.precision": "float32", "train.jit_compile": "false"}
EPS32 = float(np.finfo(np.float32).eps)
GRADIENT_BOUND = 2 ** 11 * EPS32  # of the step's largest |gradient|
LOSS_RTOL = 1e-5


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    from flow2stereo_tf.data.synthetic import render_world
    root = tmp_path_factory.mktemp("world")
    render_world(str(root), scenes=2, size=(64, 128), seed=3, difficulty="easy",
                 correspondences="none")
    return str(root)


def whole_and_split(task_class, config, micro):
    """(terms, gradients) of one batch in one pass and in passes of ``micro``, same weights."""
    keras.utils.set_random_seed(config.train.seed)
    task = task_class(config)
    task.check_inputs()
    model = task.build_model()
    batch = next(iter(task.dataset(config.train.seed, config.train.batch_size)))
    phase = task.phase(0)
    out = []
    for tc in (config.train, config.override({"train.micro_batch_size": micro}).train):
        step = TrainStep(task, model, make_optimizer(tc), tf.Variable(0, dtype=tf.int64),
                         tf.distribute.get_strategy(), tc, StaircaseSchedule.from_config(tc))
        terms, grads = tf.function(step.gradients_fn(phase), autograph=False)(batch)
        out.append(({k: float(v) for k, v in terms.items()},
                    [None if g is None else tf.convert_to_tensor(g).numpy() for g in grads]))
    return out


def assert_same_step(whole, split, terms):
    (tw, gw), (ts, gs) = whole, split
    for term in terms:
        assert abs(tw[term] - ts[term]) <= LOSS_RTOL * abs(tw[term]) + 1e-7, (term, tw[term], ts[term])
    assert len(gw) == len(gs) == 98
    assert all(g is not None for g in gw)
    scale = max(float(np.abs(a).max()) for a in gw)
    worst = max(float(np.abs(a - b).max()) for a, b in zip(gw, gs)) / scale
    assert worst <= GRADIENT_BOUND, (f"gradients differ by {worst / EPS32:.0f} eps of their largest "
                                     f"magnitude (bound {GRADIENT_BOUND / EPS32:.0f} eps)")
    assert any(float(np.abs(a).max()) > 0 for a in gw)


def test_teacher_batch_in_two_passes_equals_one_pass(world):
    """Stage 1 with masks and L_q + L_t (the terms that couple the 12 pairs of an example)."""
    from flow2stereo_tf.training.tasks.teacher import TeacherTask
    base = Config().override({"data.root": world, "data.splits": "training", "data.crop_height": 64,
                              "data.crop_width": 128, "train.batch_size": 2, **STEP})
    whole, split = whole_and_split(TeacherTask, base, 1)
    assert_same_step(whole, split, ("total", "photometric", "quadrilateral", "triangle"))
    assert whole[0]["quadrilateral"] > 0 and whole[0]["triangle"] > 0


def test_student_batch_of_four_in_four_passes_equals_one_pass(tmp_path):
    """Stage 2 (v4: L_s + L_q + L_t, online teacher), batch 4 in passes of 1."""
    from flow2stereo_tf.data.synthetic import render_world
    from flow2stereo_tf.networks.model_io import build_model, save_model
    from flow2stereo_tf.training.tasks.student import StudentTask

    root = tmp_path / "world"
    render_world(str(root), scenes=1, size=(64, 128), seed=2, correspondences="none")
    tf.keras.utils.set_random_seed(4)
    save_model(build_model(), None, str(tmp_path / "teacher"))
    base = Config().override({
        "train.stage": 2, "data.dataset": "synthetic", "data.root": str(root),
        "data.splits": "training", "data.crop_height": 64, "data.crop_width": 128,
        "self_supervision.proxy_mode": "online",
        "self_supervision.teacher_checkpoint": str(tmp_path / "teacher"),
        "self_supervision.geometric_constraints": True,
        "self_supervision.patch_height": 48, "self_supervision.patch_width": 96,
        "self_supervision.noise_probability": 1.0, "self_supervision.scale_probability": 1.0,
        "self_supervision.scale_min": 0.7, "self_supervision.scale_max": 0.9,
        "train.batch_size": 4, **STEP})
    whole, split = whole_and_split(StudentTask, base, 1)
    assert_same_step(whole, split, ("total", "self_supervision", "quadrilateral", "triangle"))


def test_accumulation_sums_every_pass():
    """Gradients and terms of a toy per-example loss: the sum over passes, not the last pass."""
    w = tf.Variable([1.0, -2.0])
    batch = {"x": tf.constant([[1.0, 2.0], [3.0, 4.0], [5.0, 6.0], [7.0, 8.0]])}

    def loss_and_grads(chunk):
        with tf.GradientTape() as tape:
            total = tf.reduce_sum(tf.square(chunk["x"] @ w[:, None])) / 4.0
        return {"total": total}, tape.gradient(total, [w])

    terms, grads = tf.function(lambda b: accumulate_micro_batches(loss_and_grads, b, 4, 1))(batch)
    x = batch["x"].numpy()
    expected_grad = 2.0 * x.T @ (x @ np.array([1.0, -2.0])) / 4.0  # numpy: d/dw mean-sum of squares
    np.testing.assert_allclose(grads[0].numpy(), expected_grad, rtol=1e-6)
    np.testing.assert_allclose(terms["total"].numpy(), np.sum((x @ [1.0, -2.0]) ** 2) / 4.0, rtol=1e-6)


def test_micro_batch_must_divide_the_batch():
    with pytest.raises(ConfigError, match="micro_batch_size"):
        Config().override({"train.batch_size": 4, "train.micro_batch_size": 3})
    with pytest.raises(ConfigError, match="per-replica"):
        micro_batch_size(2, 3)  # e.g. batch 6 over 2 replicas
    assert micro_batch_size(0, 4) == 4 and micro_batch_size(1, 4) == 1
