"""Forward-backward confidence maps M_i->j (paper Eq. 1, TF1 ``occlusion``) for all 12 pairs."""
from __future__ import annotations

from typing import Dict

import tensorflow as tf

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
