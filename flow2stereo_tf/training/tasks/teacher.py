"""Stage 1: the teacher task, L_p (+ L_q, L_t) on the 12 maps of a 4-view crop (paper Sec. 4.1)."""
from __future__ import annotations

import dataclasses
from typing import Dict

import tensorflow as tf

from flow2stereo_tf.data.pipeline import train_dataset
from flow2stereo_tf.losses.confidence import stopped_confidence_masks
from flow2stereo_tf.losses.teacher import teacher_loss
from flow2stereo_tf.networks.all_pairs import forward_all_pairs
from flow2stereo_tf.networks.model_io import build_model
from flow2stereo_tf.training.tasks.base import (
    Batch,
    FourViewTask,
    Phase,
    fixed_batch,
    per_example_losses,
)
from flow2stereo_tf.views import IMAGE_KEYS


# ----------------------------------------------------------------- stage 1
class TeacherTask(FourViewTask):
    """Stage 1: the teacher trained on all 12 cross-view maps of the 4 images.

    Loss (paper Sec. 4.3: L_p Eq. 12, L_q Eq. 13-14, L_t Eq. 15-16): L = w_p L_p + w_q L_q + w_t L_t with the weights of
    ``[loss]``; Table 3's rows are configs that set ``weight_quadrilateral`` /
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

    def build_model(self):
        return build_model(self.config)

    def dataset(self, seed: int, global_batch_size: int) -> tf.data.Dataset:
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
        outputs = forward_all_pairs(model, [images[k] for k in IMAGE_KEYS])
        flows = {pair: tf.cast(out["full_res"], tf.float32) for pair, out in outputs.items()}
        c = loss_config
        if not ((c.weight_photometric and c.use_occlusion) or c.weight_quadrilateral
                or c.weight_triangle):
            return flows, None
        return flows, stopped_confidence_masks(flows, c.occ_alpha1, c.occ_alpha2)

    def per_example_losses(self, model, batch: Batch, phase: Phase,
                           replica_batch_size: int) -> Dict[str, tf.Tensor]:
        images = fixed_batch(batch, IMAGE_KEYS, replica_batch_size)
        loss_config = self.loss_config(phase)
        flows, masks = self.flows_and_masks(model, images, loss_config)

        def one(images_b, flows_b, masks_b):
            views = [images_b[k] for k in IMAGE_KEYS]
            return teacher_loss(views, flows_b, masks_b or None, loss_config)

        return per_example_losses(one, replica_batch_size, images, flows, masks or {})
