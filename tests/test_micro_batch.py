"""``[train] micro_batch_size``: a batch split into passes trains exactly like the whole batch.

Reference: the same step with the whole batch in one pass (``micro_batch_size = 0``).  Adam
with epsilon = 1 makes the first update linear in the gradient, so equal gradients show
as equal weights (with the default 1e-8 the update is ~lr * sign(g)).
"""
import numpy as np
import pytest
import tensorflow as tf

from flow2stereo_tf.config import Config
from flow2stereo_tf.errors import ConfigError
from flow2stereo_tf.networks.model_io import load_model
from flow2stereo_tf.training.loop import train
from flow2stereo_tf.training.micro_batch import accumulate_micro_batches, micro_batch_size

STEP = {"train.steps": 1, "train.learning_rate": 0.1, "train.epsilon": 1.0, "train.seed": 5,
        "train.deterministic": True, "train.checkpoint_every": 1, "train.log_every": 1,
        "train.image_summary_every": 0, "train.precision": "float32", "train.jit_compile": "false"}


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    from flow2stereo_tf.data.synthetic import render_world
    root = tmp_path_factory.mktemp("world")
    render_world(str(root), scenes=2, size=(64, 128), seed=3, difficulty="easy",
                 correspondences="none")
    return str(root)


def weights_and_loss(config, out_dir, task=None):
    result = train(config, str(out_dir), task=task, progress=False, log=lambda m: None)
    return load_model(result.out_dir).get_weights(), result.metrics[0]


def assert_same_step(a, b, terms):
    (wa, ma), (wb, mb) = a, b
    assert len(wa) == len(wb) == 98
    for term in terms:
        assert abs(ma[term] - mb[term]) <= 1e-5 * abs(ma[term]) + 1e-7, (term, ma[term], mb[term])
    diff = max(float(np.abs(x - y).max()) for x, y in zip(wa, wb))
    assert diff < 1e-6, diff


def test_teacher_batch_in_two_passes_equals_one_pass(world, tmp_path):
    """Stage 1 with masks and L_q + L_t (the terms that couple the 12 pairs of an example)."""
    base = Config().override({"data.root": world, "data.splits": "training", "data.crop_height": 64,
                              "data.crop_width": 128, "train.batch_size": 2, **STEP})
    whole = weights_and_loss(base, tmp_path / "whole")
    split = weights_and_loss(base.override({"train.micro_batch_size": 1}), tmp_path / "split")
    assert_same_step(whole, split, ("loss", "photometric", "quadrilateral", "triangle"))
    assert whole[1]["quadrilateral"] > 0 and whole[1]["triangle"] > 0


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
    whole = weights_and_loss(base, tmp_path / "whole", StudentTask(base))
    split_cfg = base.override({"train.micro_batch_size": 1})
    split = weights_and_loss(split_cfg, tmp_path / "split", StudentTask(split_cfg))
    assert_same_step(whole, split, ("loss", "self_supervision", "quadrilateral", "triangle"))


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
