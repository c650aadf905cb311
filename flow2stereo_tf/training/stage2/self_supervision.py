"""The stage-2 self-supervision loss L_s (paper Eq. 17)."""
from __future__ import annotations

import tensorflow as tf

from flow2stereo_tf.losses.confidence import in_frame_masks
from flow2stereo_tf.losses.geometric import require_pairs
from flow2stereo_tf.losses.robust import ROBUST_EPSILON, ROBUST_Q, robust_loss
from flow2stereo_tf.views import Flows, Masks


def out_of_frame_weighted(teacher_masks: Masks, teacher_flows: Flows, weight: float) -> Masks:
    """M~_i->j times ``weight`` where the target's match p + w~_i->j(p) leaves the input.

    Args:
      teacher_masks: ``{(i, j): M~ [B,H,W,1]}``; teacher_flows: ``{(i, j): w~ [B,H,W,2]}`` on
        the student's (cropped, scaled) grid.
      weight: the weight of the out-of-frame targets (the hallucinated occlusions of the crop);
        1 returns the masks unchanged (the paper's L_s).

    Returns:
      ``{(i, j): [B,H,W,1]}``: M~ (1 + (weight - 1) (1 - in_frame(w~))), no gradient.  Not in
      the paper: a lever for the share of hallucinated pixels in L_s (docs/stage2.md).
    """
    if weight == 1.0:
        return dict(teacher_masks)
    inside = in_frame_masks({p: teacher_flows[p] for p in teacher_masks})
    return {p: tf.stop_gradient(tf.cast(m, tf.float32) * (1.0 + (weight - 1.0) * (1.0 - inside[p])))
            for p, m in teacher_masks.items()}


def self_supervision_loss(student_flows: Flows, teacher_flows: Flows, teacher_masks: Masks,
                          epsilon: float = ROBUST_EPSILON, q: float = ROBUST_Q) -> tf.Tensor:
    """L_s (Eq. 17): sum over the teacher's pairs of psi(w_i->j - w~_i->j) under M~_i->j.

    Args:
      student_flows: ``{(i, j): w_i->j [B,H,W,2]}`` of the student.
      teacher_flows: ``{(i, j): w~_i->j [B,H,W,2]}`` (targets, no gradient).
      teacher_masks: ``{(i, j): M~_i->j [B,H,W,1]}`` teacher confidence maps (no gradient).

    Returns:
      scalar; each pair normalised as robust_loss (TF1 2 sum(M) + 1e-6: for the
      2-channel flow difference that is the per-component mean).  No split into
      occluded / non-occluded pixels (the paper's change from DDFlow, whose
      distillation is the *mean* of fw and bw; Eq. 17 sums over pairs).
    """
    require_pairs(student_flows, teacher_flows, "student_flows")
    require_pairs(teacher_masks, teacher_flows, "teacher_masks")
    terms = [robust_loss(tf.cast(student_flows[p], tf.float32)
                         - tf.stop_gradient(tf.cast(teacher_flows[p], tf.float32)),
                         tf.stop_gradient(tf.cast(teacher_masks[p], tf.float32)), epsilon, q)
             for p in teacher_flows]
    if not terms:
        return tf.constant(0.0)
    return tf.add_n(terms)
