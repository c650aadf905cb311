"""The robust penalty psi of the paper (Sec. 4.3, after Eq. 12) and the masked robust mean every loss term uses."""
from __future__ import annotations

from typing import Optional

import tensorflow as tf

from flow2stereo_tf.errors import ShapeError

ROBUST_EPSILON = 0.01
ROBUST_Q = 0.4
PSI_ZERO = ROBUST_EPSILON ** ROBUST_Q  # 0.158489319..., psi(0) for the default constants


# --------------------------------------------------------------------------------------
# psi and the TF1 normalisation
# --------------------------------------------------------------------------------------

def psi(x: tf.Tensor, epsilon: float = ROBUST_EPSILON, q: float = ROBUST_Q) -> tf.Tensor:
    """Generalised Charbonnier psi(x) = (|x| + epsilon)^q, element-wise (paper, after Eq. 12)."""
    return tf.pow(tf.abs(x) + epsilon, q)


def check_mask(mask: tf.Tensor, name: str = "mask") -> None:
    if mask.shape.rank is not None and (mask.shape.rank != 4 or mask.shape[-1] not in (None, 1)):
        raise ShapeError(f"{name} must be [B,H,W,1], got shape {mask.shape}")


def robust_loss(diff: tf.Tensor, mask: Optional[tf.Tensor] = None,
                epsilon: float = ROBUST_EPSILON, q: float = ROBUST_Q) -> tf.Tensor:
    """Masked psi with the TF1 normalisation; one scalar over the batch.

    Args:
      diff: [B, H, W, C] residual (RGB difference, census distance, flow difference).
      mask: [B, H, W, 1] weights (broadcast over C), default all ones.

    Returns:
      scalar sum(psi(diff) * mask) / (2 * sum(mask) + 1e-6).

    Mirrors ``DDFlowModel.abs_robust_loss(diff, mask, q=0.4)`` (epsilon 0.01).  The
    factor 2 is independent of C (see the module docstring).
    """
    diff = tf.convert_to_tensor(diff, tf.float32)
    if mask is None:
        mask = tf.ones_like(diff[..., :1])
    mask = tf.convert_to_tensor(mask, tf.float32)
    check_mask(mask)
    total = tf.reduce_sum(psi(diff, epsilon, q) * mask)
    return total / (tf.reduce_sum(mask) * 2.0 + 1e-6)


def robust_loss_per_group(diff: tf.Tensor, mask: tf.Tensor, groups: int,
                           epsilon: float, q: float) -> tf.Tensor:
    """[groups] robust_loss of each block of a [groups*B, H, W, C] stack (group-major)."""
    weighted = psi(diff, epsilon, q) * mask
    per_row_num = tf.reduce_sum(weighted, axis=[1, 2, 3])
    per_row_den = tf.reduce_sum(mask, axis=[1, 2, 3])
    num = tf.reduce_sum(tf.reshape(per_row_num, [groups, -1]), axis=1)
    den = tf.reduce_sum(tf.reshape(per_row_den, [groups, -1]), axis=1)
    return num / (den * 2.0 + 1e-6)
