"""``[train] micro_batch_size``: a batch split into passes gives the whole batch's loss and gradients.

Reference: the same batch, model and weights in one pass (``micro_batch_size = 0``), both through
the training step's own gradient function (``TrainStep.gradients_fn``: all of a step but the
optimizer update, so the loss, the division by the global batch and the accumulation are the
loop's).

What the two paths must agree on is the sum: the passes' gradients add up to the whole batch's.
What they need not agree on are the discrete decisions inside the loss.  The forward-backward
check thresholds the flows, and one pass of 2 and two passes of 1 round the flows differently
(oneDNN picks other kernels for another batch size), so a few pixels near a threshold flip their
mask between the paths, and those pixels' loss terms appear in one gradient and not in the other:
not rounding, and different on every CPU kind and draw.  So the masks are held: the task's masks
on the whole batch (one forward, ``held_masks``) ride in the batch, every pass reads its examples'
slice (``with_held_masks``), and both paths take the same decisions.

Compared: the whole gradient (all 98 variables as one vector) in relative L2,
|g_split - g_whole| / |g_whole|, where rounding is spread over many elements; a pass left out or
counted twice moves it by one pass's gradient g_last (g - g_last or g + g_last, the same size).
Measured over 8 draws (world and weights seeds; tools/dev/tolerance_sweep.py, whose record is not
committed yet; an AMD EPYC Zen 3 with AVX2 + FMA): rounding at most 1.4e-5
(teacher) and 1.0e-5 (student); a pass dropped at least 0.43 (teacher) and 0.33 (student).  The
bound 3e-4 is 20x above the rounding and 1000x below the bug; the masks left free gave up to 2.2e-4
on that CPU (a draw of flips, not a property of the code).
"""
import contextlib
import sys
from unittest import mock

import keras
import numpy as np
import pytest
import tensorflow as tf

from flow2stereo_tf.config import Config
from flow2stereo_tf.errors import ConfigError
from flow2stereo_tf.training import step as step_module
from flow2stereo_tf.training.micro_batch import accumulate_micro_batches, micro_batch_size
from flow2stereo_tf.training.optimizer import StaircaseSchedule, make_optimizer
from flow2stereo_tf.training.step import TrainStep
from flow2stereo_tf.views import PAIRS

STEP = {"train.precision": "float32", "train.jit_compile": "false"}
GRADIENT_BOUND = 3e-4  # relative L2 of the whole gradient (module docstring)
LOSS_RTOL = 1e-5
FLIPS = "none: the fb-check masks are held (computed once, the same for both paths)"


def _held_key(module, pair) -> str:
    return f"held_{module.__name__.rsplit('.', 1)[-1]}_{pair[0]}_{pair[1]}"


def with_held_masks(task_class, modules):
    """``task_class`` whose fb-check masks (``stopped_confidence_masks`` as each of ``modules``
    calls it) are the batch's held ones - sliced per pass like the images - not its flows'."""

    class HeldMasks(task_class):
        def held_masks(self, model, batch, phase):
            """The masks this task computes on the whole batch, as batch entries (one eager pass)."""
            seen = {}

            def recording(module, real):
                def masks(flows, *args):
                    seen[module] = real(flows, *args)
                    return seen[module]
                return masks

            with contextlib.ExitStack() as stack:
                for m in modules:
                    stack.enter_context(mock.patch.object(
                        m, "stopped_confidence_masks", recording(m, m.stopped_confidence_masks)))
                super().per_example_losses(model, batch, phase, int(batch["image_1"].shape[0]))
            assert set(seen) == set(modules), "a module no longer calls stopped_confidence_masks"
            return {_held_key(m, p): v for m, masks in seen.items() for p, v in masks.items()}

        def per_example_losses(self, model, batch, phase, replica_batch_size):
            with contextlib.ExitStack() as stack:
                for m in modules:
                    held = {p: batch[_held_key(m, p)] for p in PAIRS}
                    stack.enter_context(mock.patch.object(
                        m, "stopped_confidence_masks", lambda flows, *_, held=held: dict(held)))
                return super().per_example_losses(model, batch, phase, replica_batch_size)
    return HeldMasks


def drop_the_last_pass(loss_and_grads, batch, replica_batch, micro_batch):
    """The bug the tests exist for, planted (``--plant``): the last pass is left out."""
    if micro_batch >= replica_batch:
        return accumulate_micro_batches(loss_and_grads, batch, replica_batch, micro_batch)
    kept = replica_batch - micro_batch
    return accumulate_micro_batches(loss_and_grads, {k: v[:kept] for k, v in batch.items()},
                                    kept, micro_batch)


def whole_and_split(task_class, config, micro, modules):
    """(terms, gradients) of one batch in one pass and in passes of ``micro``, same weights and
    the same (held) masks."""
    keras.utils.set_random_seed(config.train.seed)
    task = with_held_masks(task_class, modules)(config)
    task.check_inputs()
    model = task.build_model()
    batch = next(iter(task.dataset(config.train.seed, config.train.batch_size)))
    phase = task.phase(0)
    batch = {**batch, **task.held_masks(model, batch, phase)}
    out = []
    for tc in (config.train, config.override({"train.micro_batch_size": micro}).train):
        step = TrainStep(task, model, make_optimizer(tc), tf.Variable(0, dtype=tf.int64),
                         tf.distribute.get_strategy(), tc, StaircaseSchedule.from_config(tc))
        terms, grads = tf.function(step.gradients_fn(phase), autograph=False)(batch)
        out.append(({k: float(v) for k, v in terms.items()},
                    [None if g is None else tf.convert_to_tensor(g).numpy() for g in grads]))
    return out


def check_same_step(whole, split, terms, gap):
    (tw, gw), (ts, gs) = whole, split
    assert len(gw) == len(gs) == 98
    assert all(g is not None for g in gw) and all(g is not None for g in gs)
    norm = np.sqrt(sum(float(np.sum(np.square(a, dtype=np.float64))) for a in gw))
    assert norm > 0
    difference = np.sqrt(sum(float(np.sum(np.square(a.astype(np.float64) - b))) for a, b in zip(gw, gs)))
    gap.check("gradient, relative L2", difference / norm, GRADIENT_BOUND, FLIPS)
    worst = max(abs(tw[t] - ts[t]) / max(abs(tw[t]), 1e-7) for t in terms)
    gap.check("loss terms, relative", worst, LOSS_RTOL, FLIPS)


@pytest.mark.slow  # a long training / benchmark / conversion: CI's slow step
def test_teacher_batch_in_two_passes_equals_one_pass(tmp_path, draw, gap, planted, monkeypatch):
    """Stage 1 with masks and L_q + L_t (the terms that couple the 12 pairs of an example)."""
    from flow2stereo_tf.data.synthetic import render_world
    from flow2stereo_tf.training.tasks.teacher import TeacherTask
    render_world(str(tmp_path), scenes=2, size=(64, 128), seed=3 + draw, difficulty="easy",
                 correspondences="none")
    if planted:
        monkeypatch.setattr(step_module, "accumulate_micro_batches", drop_the_last_pass)
    base = Config().override({"data.root": str(tmp_path), "data.splits": "training",
                              "data.crop_height": 64, "data.crop_width": 128, "train.batch_size": 2,
                              "train.seed": 5 + draw, **STEP})
    whole, split = whole_and_split(TeacherTask, base, 1, [sys.modules[TeacherTask.__module__]])
    check_same_step(whole, split, ("total", "photometric", "quadrilateral", "triangle"), gap)
    assert whole[0]["quadrilateral"] > 0 and whole[0]["triangle"] > 0


@pytest.mark.slow  # a long training / benchmark / conversion: CI's slow step
def test_student_batch_of_four_in_four_passes_equals_one_pass(tmp_path, draw, gap, planted, monkeypatch):
    """Stage 2 (v4: L_s + L_q + L_t, online teacher), batch 4 in passes of 1; the teacher's masks
    and the student's own are held."""
    from flow2stereo_tf.data.synthetic import render_world
    from flow2stereo_tf.networks.model_io import build_model, save_model
    from flow2stereo_tf.training.stage2 import targets as teacher_targets
    from flow2stereo_tf.training.stage2.task import StudentTask

    root = tmp_path / "world"
    render_world(str(root), scenes=1, size=(64, 128), seed=2 + draw, correspondences="none")
    tf.keras.utils.set_random_seed(4 + draw)
    save_model(build_model(), None, str(tmp_path / "teacher"))
    if planted:
        monkeypatch.setattr(step_module, "accumulate_micro_batches", drop_the_last_pass)
    base = Config().override({
        "train.stage": 2, "data.dataset": "synthetic", "data.root": str(root),
        "data.splits": "training", "data.crop_height": 64, "data.crop_width": 128,
        "self_supervision.targets_mode": "online",
        "self_supervision.teacher_checkpoint": str(tmp_path / "teacher"),
        "self_supervision.geometric_constraints": True,
        "self_supervision.patch_height": 48, "self_supervision.patch_width": 96,
        "self_supervision.noise_probability": 1.0, "self_supervision.scale_probability": 1.0,
        "self_supervision.scale_min": 0.7, "self_supervision.scale_max": 0.9,
        "train.batch_size": 4, "train.seed": 5 + draw, **STEP})
    modules = [teacher_targets, sys.modules[StudentTask.__module__]]
    whole, split = whole_and_split(StudentTask, base, 1, modules)
    check_same_step(whole, split, ("total", "self_supervision", "quadrilateral", "triangle"), gap)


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
