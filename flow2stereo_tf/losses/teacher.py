"""The stage-1 objective: L = L_p + lambda_1 L_q + lambda_2 L_t (paper Sec. 4.3, unnumbered)."""
from __future__ import annotations

from typing import Dict, Optional

import tensorflow as tf

from flow2stereo_tf.config import LossConfig
from flow2stereo_tf.losses.confidence import confidence_masks
from flow2stereo_tf.losses.stage_terms import configured_geometric_losses, configured_photometric_loss
from flow2stereo_tf.views import Flows, Masks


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
      terms are unweighted (L_p Eq. 12, L_q Eq. 13-14, L_t Eq. 15-16), "total" is the
      weighted sum.  A term whose weight is 0 is not computed and reported as 0.0.
    """
    cfg = getattr(config, "loss", config) if config is not None else LossConfig()
    w_p, w_q, w_t = cfg.weight_photometric, cfg.weight_quadrilateral, cfg.weight_triangle
    geometric_on = w_q != 0 or w_t != 0
    need_masks = (w_p != 0 and cfg.use_occlusion) or (
        geometric_on and cfg.geometric_masks == "confident")
    if masks is None and need_masks:
        masks = confidence_masks(flows, cfg.occ_alpha1, cfg.occ_alpha2)
    zero = tf.constant(0.0)
    photometric = zero
    if w_p != 0:
        photometric = configured_photometric_loss(images, flows, masks, cfg)
    geometric = {"quadrilateral": zero, "triangle": zero}
    if geometric_on:
        geometric = configured_geometric_losses(flows, masks, cfg)
    total = (w_p * photometric + w_q * geometric["quadrilateral"]
             + w_t * geometric["triangle"])
    return {"photometric": photometric, "quadrilateral": geometric["quadrilateral"],
            "triangle": geometric["triangle"], "total": total}
