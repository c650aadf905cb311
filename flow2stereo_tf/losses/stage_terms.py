"""The photometric and geometric terms as ``[loss]`` configures them, shared by both stages.

The stage-1 objective (:mod:`.teacher`) and the stage-2 objective (:mod:`.student`) take
L_p (Eq. 12) and L_q / L_t (Eq. 13-16) from here, so that a ``[loss]`` key (the census
kind, the robust constants, ``recompute``, ``geometric_masks``, ``geometric_reduction``)
means the same thing in both stages.
"""
from __future__ import annotations

from typing import Dict, Optional

import tensorflow as tf

from flow2stereo_tf.config import LossConfig
from flow2stereo_tf.hardware import resolve_census_kernel
from flow2stereo_tf.losses.confidence import geometric_masks
from flow2stereo_tf.losses.geometric import geometric_losses
from flow2stereo_tf.losses.photometric import photometric_loss
from flow2stereo_tf.views import Flows, Masks


def configured_photometric_loss(images, flows: Flows, masks: Optional[Masks],
                                config: LossConfig) -> tf.Tensor:
    """L_p (Eq. 12) of ``flows`` on ``images``; the masks only when ``use_occlusion``.

    ``[loss] recompute = photometric`` puts its warps and census maps under
    ``tf.recompute_grad`` (the same value and gradients); ``[loss] census_kernel = auto`` is
    this machine's training choice (``hardware.AUTO``).  Returns a scalar.
    """
    return photometric_loss(images, flows, masks if config.use_occlusion else None,
                            config.photometric, config.census_max_distance,
                            config.robust_epsilon, config.robust_q,
                            config.recompute == "photometric",
                            resolve_census_kernel(config.census_kernel))


def configured_geometric_losses(flows: Flows, masks: Optional[Masks], config: LossConfig
                                ) -> Dict[str, tf.Tensor]:
    """{"quadrilateral": L_q, "triangle": L_t} (Eq. 13-16), unweighted scalars.

    The pixels are those of ``[loss] geometric_masks`` (``masks`` are the confidence maps);
    a family whose weight is 0 is not computed and is 0.0.
    """
    return geometric_losses(flows, geometric_masks(flows, masks, config.geometric_masks),
                            config.weight_quadrilateral != 0, config.weight_triangle != 0,
                            config.robust_epsilon, config.robust_q, config.geometric_reduction)
