"""The stage-2 objective: L_s (paper Eq. 17) under the variant's mask, plus v4's L_q / L_t.

The paper applies only L_s in stage 2 (Sec. 4.3); the variants of ``configs/stage2_v*.ini``
(docs/stage2.md) differ in its mask and in the terms they add:

* v2 / v3 / v4 (paper): M~_i->j, every teacher-confident pixel, occluded or not;
* v1 (DDFlow / SelFlow, ``[self_supervision] distinguish_occlusion``): :func:`v1_mask`,
  the pixels confident for the teacher but not for the student;
* v4 (``geometric_constraints``): L_q / L_t (Eq. 13-16) of the student's flows under the
  student's confidence maps, as in stage 1;
* DDFlow's extra census loss (``photometric_weight``): L_p (Eq. 12) on the clean images.
"""
from __future__ import annotations

from typing import Dict

import tensorflow as tf

from flow2stereo_tf.config import Config
from flow2stereo_tf.losses.stage_terms import configured_geometric_losses, configured_photometric_loss
from flow2stereo_tf.training.stage2.self_supervision import out_of_frame_weighted, self_supervision_loss


def v1_mask(teacher_mask: tf.Tensor, student_mask: tf.Tensor) -> tf.Tensor:
    """DDFlow's distillation mask clip(O_s - O_t, 0, 1) from confidence maps M = 1 - O.

    teacher_mask, student_mask: [B, H, W, 1] 0/1 confidence.  Returns [B, H, W, 1]:
    1 where the teacher is confident and the student is not.
    """
    occ_s = 1.0 - tf.cast(student_mask, tf.float32)
    occ_t = 1.0 - tf.cast(teacher_mask, tf.float32)
    return tf.clip_by_value(occ_s - occ_t, 0.0, 1.0)


def student_loss(student_flows, teacher_flows, teacher_masks, config: Config,
                 student_masks=None, images=None, photometric_weight: float = 0.0
                 ) -> Dict[str, tf.Tensor]:
    """The stage-2 loss of one batch (all tensors [B, ...]; see the module docstring).

    ``total = w_s L_s [+ w_q L_q + w_t L_t (v4)] [+ photometric_weight L_p]``.

    Args:
      student_flows, teacher_flows: {pair: [B,H,W,2]}; teacher_masks: {pair: [B,H,W,1]}.
      config: uses ``[self_supervision] distinguish_occlusion, geometric_constraints`` and
        ``[loss]`` (weights, robust constants, photometric kind, ``recompute``).
      student_masks: {pair: [B,H,W,1]} student confidence (needed for v1, v4 and L_p).
      images: {view: [B,H,W,3]} the student's clean inputs (needed for L_p only).
    Returns:
      {"self_supervision", ["quadrilateral", "triangle"], ["photometric"], "total"} scalars.
    """
    ss, lc = config.self_supervision, config.loss
    masks = teacher_masks
    if ss.distinguish_occlusion:
        masks = {p: v1_mask(teacher_masks[p], student_masks[p]) for p in teacher_flows}
    masks = out_of_frame_weighted(masks, teacher_flows, ss.out_of_frame_weight)
    ls = self_supervision_loss(student_flows, teacher_flows, masks, lc.robust_epsilon, lc.robust_q)
    terms = {"self_supervision": ls}
    total = lc.weight_self_supervision * ls
    if ss.geometric_constraints:
        geo = configured_geometric_losses(student_flows, student_masks, lc)
        terms.update(geo)
        total += lc.weight_quadrilateral * geo["quadrilateral"] + lc.weight_triangle * geo["triangle"]
    if photometric_weight:
        lp = configured_photometric_loss(images, student_flows, student_masks, lc)
        terms["photometric"] = lp
        total += photometric_weight * lp
    terms["total"] = total
    return terms
