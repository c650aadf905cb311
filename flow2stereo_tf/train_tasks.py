"""Stage-specific pieces of training ("tasks"), plugged into :func:`flow2stereo_tf.train.train`.

The loop (``train.py``) owns everything that does not depend on the stage:
strategy, optimiser and learning-rate schedule, the deterministic data stream,
checkpoints, logs, the NaN guard.  A task owns what does: which model to
build, which data to read and which loss to compute.  Stage 1 is
:class:`TeacherTask`; stage 2 (issue 6) adds a student task with the same
interface - its model, a dataset carrying the teacher proxies (or a frozen
teacher built in :meth:`TrainTask.build_model`), and L_s.

Losses are returned **per example** ([B] tensors); the loop sums them and
divides by the GLOBAL batch, so N replicas x batch b give the same update as
one replica x batch N*b (see :func:`per_example_losses`).
"""
from __future__ import annotations

import dataclasses
from typing import Callable, Dict, Mapping, Optional

import numpy as np
import tensorflow as tf

from .config import Config
from .errors import ConfigError

Batch = Dict[str, tf.Tensor]
Phase = Dict[str, bool]
IMAGE_KEYS = ("image_1", "image_2", "image_3", "image_4")


class TrainTask:
    """Interface of a training stage.  Subclasses override every method.

    Attributes:
      name: short name used in logs ("teacher", "student").
      loss_names: the loss terms (besides "total") logged every ``log_every`` steps.
    """

    name = "task"
    loss_names: tuple = ()

    def __init__(self, config: Config):
        self.config = config

    def build_model(self):
        """The model to train; called inside ``strategy.scope()`` and the precision policy."""
        raise NotImplementedError

    def dataset(self, seed: int, global_batch_size: int) -> tf.data.Dataset:
        """An infinite dataset of batches (dicts of [global_batch, ...] tensors).

        It must be a deterministic function of ``seed``: the loop builds the data
        stream from blocks of steps, each block from its own seed (see train.py).
        """
        raise NotImplementedError

    def phase(self, step: int) -> Phase:
        """Python flags that change the loss graph at a given 0-based step.

        The loop traces one train step per distinct phase (stage 1: two, with and
        without occlusion masks).
        """
        return {}

    def per_example_losses(self, model, batch: Batch, phase: Phase,
                           replica_batch_size: int) -> Dict[str, tf.Tensor]:
        """``{"total": [B], term: [B], ...}`` float32 losses of each example in ``batch``."""
        raise NotImplementedError

    def summary_images(self, model, batch: Batch) -> Dict[str, np.ndarray]:
        """Occasional images for TensorBoard: ``{name: uint8 [H, W, 3]}`` (may be empty)."""
        return {}


# ----------------------------------------------------------------- helpers
def slice_example(tensors: Mapping, index: int) -> Dict:
    """Example ``index`` of every [B, ...] tensor in a dict, keeping the batch axis (size 1)."""
    return {k: v[index:index + 1] for k, v in tensors.items()}


def per_example_losses(loss_fn: Callable[..., Dict[str, tf.Tensor]], batch_size: int,
                       *dicts: Mapping) -> Dict[str, tf.Tensor]:
    """Run a whole-batch loss once per example and stack the results into [B] tensors.

    Why: the TF1 losses normalise by mask sums over the *whole batch*, so a
    batch loss cannot be split across replicas.  Per-example values, summed and
    divided by the global batch (the loop does this), are the same for any
    split.  For batch 1 - the paper's teacher batch - the one per-example value
    is exactly the TF1 batch loss.

    ``batch_size`` must be static (the per-replica batch); the loop unrolls it,
    which costs nothing at the teacher's batch 1 and little at the student's 4.
    """
    results = [loss_fn(*(slice_example(d, b) for d in dicts)) for b in range(batch_size)]
    return {k: tf.stack([tf.cast(tf.reshape(r[k], []), tf.float32) for r in results])
            for k in results[0]}


def _fixed_batch(batch: Batch, keys, batch_size: int) -> Batch:
    # Distributed datasets may leave the per-replica batch axis unknown; the
    # per-example unrolling needs it static.
    return {k: tf.ensure_shape(batch[k], [batch_size, None, None, 3]) for k in keys}


def flow_image(flow: np.ndarray) -> np.ndarray:
    """uint8 RGB colouring of one [H, W, 2] flow (Middlebury wheel)."""
    from .visualize import flow_to_color
    return flow_to_color(flow)


def disparity_image(disp: np.ndarray) -> np.ndarray:
    """uint8 RGB colouring of one [H, W] disparity (KITTI devkit colours)."""
    from .visualize import disparity_to_color
    return disparity_to_color(np.maximum(disp, 0.0))


# ----------------------------------------------------------------- stage 1
class TeacherTask(TrainTask):
    """Stage 1: the teacher trained on all 12 cross-view maps of the 4 images.

    Loss (paper Eq. 12-16): L = w_p L_p + w_q L_q + w_t L_t with the weights of
    ``[loss]``; Table 1's rows are configs that set ``weight_quadrilateral`` /
    ``weight_triangle`` to 0.  The forward-backward confidence masks are
    computed on the ``full_res`` flows with no gradient; during the first
    ``[train] no_occlusion_steps`` steps (TF1's first phase) and whenever
    ``[loss] use_occlusion = false`` every mask is 1; during the first
    ``[train] geometric_start_step`` steps L_q and L_t are off (an L_p warm-up).

    Args:
      config: the full config.
      samples: optional list of 4-view samples; default: discovered under
        ``[data] root`` and ``splits``.
    """

    name = "teacher"
    loss_names = ("photometric", "quadrilateral", "triangle")

    def __init__(self, config: Config, samples=None):
        super().__init__(config)
        self._samples = samples

    def build_model(self):
        from .checkpoint import build_model
        return build_model(self.config)

    def samples(self):
        if self._samples is None:
            from .data.kitti import find_multiview_samples
            if not self.config.data.root:
                raise ConfigError("[data] root is empty: set it to the dataset folder "
                                  "(e.g. --set data.root=/data/kitti)")
            self._samples = find_multiview_samples(self.config.data.root, self.config.data.splits)
        return self._samples

    def dataset(self, seed: int, global_batch_size: int) -> tf.data.Dataset:
        from .data.pipeline import train_dataset
        return train_dataset(self.samples(), self.config, seed, batch_size=global_batch_size)

    def phase(self, step: int) -> Phase:
        train, loss = self.config.train, self.config.loss
        use = loss.use_occlusion and step >= train.no_occlusion_steps
        # Without L_q and L_t there is nothing to switch on: one phase, one traced step.
        geometric = step >= train.geometric_start_step or not (
            loss.weight_quadrilateral or loss.weight_triangle)
        return {"use_occlusion": bool(use), "geometric": bool(geometric)}

    def loss_config(self, phase: Phase):
        """``[loss]`` for this phase: TF1's no-occlusion phase turns the masks off in L_p;
        before ``[train] geometric_start_step`` the weights of L_q and L_t are 0."""
        cfg = self.config.loss
        if cfg.use_occlusion and not phase.get("use_occlusion", True):
            cfg = dataclasses.replace(cfg, use_occlusion=False)
        if not phase.get("geometric", True):
            cfg = dataclasses.replace(cfg, weight_quadrilateral=0.0, weight_triangle=0.0)
        return cfg

    def flows_and_masks(self, model, images: Batch, loss_config):
        """Full-resolution flows of the 12 pairs and their confidence masks (no gradient).

        Masks are None when no term uses them (L_p without occlusion and
        weight 0 for L_q and L_t); ``teacher_loss`` then skips them too.
        """
        from .geometry import forward_all_pairs
        from .losses import confidence_masks

        outputs = forward_all_pairs(model, [images[k] for k in IMAGE_KEYS])
        flows = {pair: tf.cast(out["full_res"], tf.float32) for pair, out in outputs.items()}
        c = loss_config
        if not ((c.weight_photometric and c.use_occlusion) or c.weight_quadrilateral
                or c.weight_triangle):
            return flows, None
        # The masks are thresholds (no useful gradient); stopping the flows'
        # gradient here also keeps the fb warps out of the backward pass.
        masks = confidence_masks({p: tf.stop_gradient(f) for p, f in flows.items()},
                                 c.occ_alpha1, c.occ_alpha2)
        return flows, {p: tf.stop_gradient(m) for p, m in masks.items()}

    def per_example_losses(self, model, batch: Batch, phase: Phase,
                           replica_batch_size: int) -> Dict[str, tf.Tensor]:
        from .losses import teacher_loss

        images = _fixed_batch(batch, IMAGE_KEYS, replica_batch_size)
        loss_config = self.loss_config(phase)
        flows, masks = self.flows_and_masks(model, images, loss_config)

        def one(images_b, flows_b, masks_b):
            views = [images_b[k] for k in IMAGE_KEYS]
            return teacher_loss(views, flows_b, masks_b or None, loss_config)

        return per_example_losses(one, replica_batch_size, images, flows, masks or {})

    def summary_images(self, model, batch: Batch) -> Dict[str, np.ndarray]:
        im = {k: batch[k][:1] for k in ("image_1", "image_2", "image_3")}
        flow_13 = model([im["image_1"], im["image_3"]], training=False)["full_res"][0].numpy()
        flow_12 = model([im["image_1"], im["image_2"]], training=False)["full_res"][0].numpy()
        to_uint8 = lambda x: np.clip(np.asarray(x) * 255.0 + 0.5, 0, 255).astype(np.uint8)
        return {
            "image_1": to_uint8(im["image_1"][0]),
            "flow_1_3": flow_image(flow_13),
            # Left-to-right stereo map: disparity d = -u (docs/fidelity.md).
            "disparity_1_2": disparity_image(-flow_12[..., 0]),
        }


def make_task(config: Config) -> TrainTask:
    """The task of ``[train] stage``: 1 = :class:`TeacherTask`, 2 = ``stage2.StudentTask``."""
    if config.train.stage == 1:
        return TeacherTask(config)
    try:
        from .stage2 import StudentTask  # stage 2 (issue 6)
    except ModuleNotFoundError as e:
        if e.name != "flow2stereo_tf.stage2":
            raise
        raise ConfigError("[train] stage = 2: the student task is not available in this version") from None
    return StudentTask(config)
