"""Forward-backward confidence maps M_i->j (paper Sec. 4.2, TF1 ``occlusion``) for all 12 pairs."""
from __future__ import annotations

from typing import Dict

import tensorflow as tf

from flow2stereo_tf.config import choices
from flow2stereo_tf.ops.occlusion import occlusion
from flow2stereo_tf.views import Flows, Pair


def confidence_masks(flows: Flows, alpha1: float = 0.01, alpha2: float = 0.5
                     ) -> Dict[Pair, tf.Tensor]:
    """Forward-backward confidence maps M_i->j = 1 - occ_i->j.

    Args:
      flows: ``{(i, j): w_i->j [B,H,W,2]}``.
      alpha1, alpha2: fb-check tolerances (0.01, 0.5; config ``occ_alpha1/2``).

    Returns:
      ``{(i, j): M_i->j [B,H,W,1]}`` (float 0/1, no gradient) for every pair whose
      reverse (j, i) is also in ``flows``; pairs without a reverse are left out.

    Mirrors ``mask = 1 - occ`` with ``utils.occlusion`` of DDFlow (stage-1 confident
    maps of the paper, Sec. 4.2).
    """
    masks: Dict[Pair, tf.Tensor] = {}
    for (i, j) in flows:
        if (j, i) not in flows or (i, j) in masks:
            continue
        occ_ij, occ_ji = occlusion(flows[(i, j)], flows[(j, i)], alpha1, alpha2)
        masks[(i, j)] = 1.0 - occ_ij
        masks[(j, i)] = 1.0 - occ_ji
    return masks


def stopped_confidence_masks(flows: Flows, alpha1: float = 0.01, alpha2: float = 0.5
                             ) -> Dict[Pair, tf.Tensor]:
    """:func:`confidence_masks` of ``flows`` with the gradient stopped on both sides.

    The masks are thresholds (no useful gradient); stopping the flows' gradient before the
    check also keeps the fb warps out of the backward pass.  Both stages' losses (the
    teacher's masks, the student's own masks) and the teacher's targets use this.
    """
    masks = confidence_masks({p: tf.stop_gradient(f) for p, f in flows.items()}, alpha1, alpha2)
    return {p: tf.stop_gradient(m) for p, m in masks.items()}


def in_frame_masks(flows: Flows) -> Dict[Pair, tf.Tensor]:
    """M_i->j = 1 where p + w_i->j(p) lands inside the image, 0 where it leaves the frame.

    Args:
      flows: ``{(i, j): w_i->j [B,H,W,2]}`` in pixels, (u, v) order.

    Returns:
      ``{(i, j): [B,H,W,1]}`` float 0/1 with no gradient: x + u in [0, W-1] and y + v in
      [0, H-1] (the grid ``ops.warp`` samples without clamping).

    A geometric occlusion check without the forward-backward test: it masks the pixels whose
    correspondence is out of view (most of the occlusion in driving scenes) but keeps the
    visible pixels a wrong map makes fb-inconsistent.  ``[loss] geometric_masks = in_frame``
    puts L_q / L_t under these maps (a try, not the paper: Sec. 3.2 applies the constraints
    to confident pixels).
    """
    masks: Dict[Pair, tf.Tensor] = {}
    for pair, flow in flows.items():
        flow = tf.stop_gradient(tf.cast(flow, tf.float32))
        shape = tf.shape(flow)
        h, w = shape[1], shape[2]
        xs = tf.cast(tf.range(w), tf.float32)[tf.newaxis, tf.newaxis, :] + flow[..., 0]
        ys = tf.cast(tf.range(h), tf.float32)[tf.newaxis, :, tf.newaxis] + flow[..., 1]
        inside = ((xs >= 0.0) & (xs <= tf.cast(w - 1, tf.float32))
                  & (ys >= 0.0) & (ys <= tf.cast(h - 1, tf.float32)))
        masks[pair] = tf.cast(inside, tf.float32)[..., tf.newaxis]
    return masks


GEOMETRIC_MASKS = choices("loss", "geometric_masks")


def geometric_masks(flows: Flows, confident: Dict[Pair, tf.Tensor], mode: str = "confident"
                    ) -> Dict[Pair, tf.Tensor]:
    """The masks L_q / L_t are taken under (``[loss] geometric_masks``).

    ``confident``: the confidence maps ``confident`` as given (the paper); ``in_frame``:
    :func:`in_frame_masks` of ``flows`` (``confident`` is not read and may be None).
    """
    if mode == "confident":
        return confident
    if mode == "in_frame":
        return in_frame_masks(flows)
    raise ValueError(f"geometric masks must be one of {GEOMETRIC_MASKS}, got {mode!r}")
