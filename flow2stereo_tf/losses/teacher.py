"""The stage-1 objective: L_p + lambda_q L_q + lambda_t L_t (paper Sec. 4.3, an unnumbered equation)."""
from __future__ import annotations

from typing import Dict, Optional

import tensorflow as tf

from flow2stereo_tf.config import LossConfig
from flow2stereo_tf.losses.confidence import confidence_masks, geometric_masks
from flow2stereo_tf.losses.geometric import geometric_losses
from flow2stereo_tf.losses.photometric import photometric_loss
from flow2stereo_tf.views import Flows, Masks

# --------------------------------------------------------------------------------------
# L = L_p + 0.1 L_q + 0.2 L_t (stage 1) and L_s (Eq. 17, stage 2)
# --------------------------------------------------------------------------------------

def teacher_loss(images, flows: Flows, masks: Optional[Masks] = None, config=None
                 ) -> Dict[str, tf.Tensor]:
    """Stage-1 loss L = w_p L_p + w_q L_q + w_t L_t (paper: 1, lambda_1 = 0.1, lambda_2 = 0.2).

    Args:
      images: the 4 views ([B,4,H,W,3], list or dict; RGB in [0, 1]).
      flows: ``{(i, j): w_i->j [B,H,W,2]}`` for all 12 pairs, full resolution.
      masks: confidence maps; None = ``confidence_masks(flows, occ_alpha1, occ_alpha2)``.
      config: ``LossConfig`` (or a ``Config``, its ``loss`` section is used); None =
        defaults.  ``photometric`` picks census / abs_robust; ``use_occlusion = False``
        drops the masks from L_p only (TF1's first, no-occlusion phase) - the
        geometric terms use the confidence maps whatever the phase, as the paper
        applies them "only to those confident pixels" (``geometric_masks =
        in_frame``: the in-frame maps of ``in_frame_masks`` instead).

    Returns:
      {"photometric", "quadrilateral", "triangle", "total"} scalars; the three
      terms are unweighted, "total" is the weighted sum.  A term whose weight is
      0 is not computed and reported as 0.0.
    """
    cfg = getattr(config, "loss", config) if config is not None else LossConfig()
    eps, q = cfg.robust_epsilon, cfg.robust_q
    w_p, w_q, w_t = cfg.weight_photometric, cfg.weight_quadrilateral, cfg.weight_triangle
    geometric_on = w_q != 0 or w_t != 0
    need_masks = (w_p != 0 and cfg.use_occlusion) or (
        geometric_on and cfg.geometric_masks == "confident")
    if masks is None and need_masks:
        masks = confidence_masks(flows, cfg.occ_alpha1, cfg.occ_alpha2)
    zero = tf.constant(0.0)
    photometric = zero
    if w_p != 0:
        photometric = photometric_loss(images, flows, masks if cfg.use_occlusion else None,
                                       cfg.photometric, cfg.census_max_distance, eps, q,
                                       cfg.recompute)
    geometric = {"quadrilateral": zero, "triangle": zero}
    if geometric_on:
        geometric = geometric_losses(flows, geometric_masks(flows, masks, cfg.geometric_masks),
                                     w_q != 0, w_t != 0, eps, q, cfg.geometric_reduction)
    total = (w_p * photometric + w_q * geometric["quadrilateral"]
             + w_t * geometric["triangle"])
    return {"photometric": photometric, "quadrilateral": geometric["quadrilateral"],
            "triangle": geometric["triangle"], "total": total}
