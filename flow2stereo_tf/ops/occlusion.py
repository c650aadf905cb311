"""Forward-backward consistency (occlusion) check.

Mirrors ``utils.occlusion(flow_fw, flow_bw)`` of DDFlow (identical in SelFlow),
with the UnFlow constants alpha1 = 0.01, alpha2 = 0.5:

    w^_b = warp(w_b, w_f)                       (w_b sampled where w_f points)
    occluded(p)  iff  |w_f + w^_b|^2 > alpha1 (|w_f|^2 + |w^_b|^2) + alpha2

strictly greater, as a float 0/1 map with no gradient; symmetric for the
backward direction.  The warp is :func:`flow2stereo_tf.ops.warp.warp`, with the
original's quirks: a sample at or beyond the last row/column returns 0, so a
pixel whose correspondence leaves the image is marked occluded unless its flow
is tiny (|w|^2 <= 0.5 / 0.99).
"""
from __future__ import annotations

from typing import Tuple

import tensorflow as tf

from flow2stereo_tf.errors import ShapeError
from flow2stereo_tf.ops.warp import warp


def _as_float32(x) -> tf.Tensor:
    """The flow as float32: the check's sums and thresholds always run in float32 (a 16-bit
    flow from a mixed-precision network is cast first; float32 input is unchanged)."""
    if isinstance(x, (tf.Tensor, tf.Variable)) and x.dtype != tf.float32:
        return tf.cast(x, tf.float32)
    return tf.convert_to_tensor(x, tf.float32)


def _length_sq(x: tf.Tensor) -> tf.Tensor:
    return tf.reduce_sum(tf.square(x), axis=3, keepdims=True)


def _check_flows(flow_fw: tf.Tensor, flow_bw: tf.Tensor) -> None:
    for name, f in (("flow_fw", flow_fw), ("flow_bw", flow_bw)):
        if f.shape.rank is not None and (f.shape.rank != 4 or f.shape[-1] not in (None, 2)):
            raise ShapeError(f"{name} must be [B,H,W,2], got shape {f.shape}")
    if flow_fw.shape.is_fully_defined() and flow_bw.shape.is_fully_defined() \
            and flow_fw.shape != flow_bw.shape:
        raise ShapeError(f"flow_fw {flow_fw.shape} and flow_bw {flow_bw.shape} differ in shape")


def occlusion_margin(flow_fw: tf.Tensor, flow_bw: tf.Tensor, alpha1: float = 0.01,
                     alpha2: float = 0.5) -> Tuple[tf.Tensor, tf.Tensor]:
    """Test value minus threshold of the fb check, both directions.

    Args:
      flow_fw: [B, H, W, 2] map 1 -> 2; flow_bw: [B, H, W, 2] map 2 -> 1.

    Returns:
      (margin_fw, margin_bw), each [B, H, W, 1]:
      |w_f + w^_b|^2 - (alpha1 (|w_f|^2 + |w^_b|^2) + alpha2); occluded iff > 0.
      Differentiable (a diagnostic; the masks come from :func:`occlusion`).
    """
    flow_fw = _as_float32(flow_fw)
    flow_bw = _as_float32(flow_bw)
    _check_flows(flow_fw, flow_bw)
    bw_warped = warp(flow_bw, flow_fw)
    fw_warped = warp(flow_fw, flow_bw)
    margin_fw = _length_sq(flow_fw + bw_warped) - (
        alpha1 * (_length_sq(flow_fw) + _length_sq(bw_warped)) + alpha2)
    margin_bw = _length_sq(flow_bw + fw_warped) - (
        alpha1 * (_length_sq(flow_bw) + _length_sq(fw_warped)) + alpha2)
    return margin_fw, margin_bw


def occlusion(flow_fw: tf.Tensor, flow_bw: tf.Tensor, alpha1: float = 0.01,
              alpha2: float = 0.5) -> Tuple[tf.Tensor, tf.Tensor]:
    """Forward-backward occlusion maps (1 = occluded / not confident).

    Args:
      flow_fw: [B, H, W, 2] map i -> j (pixels, u right, v down).
      flow_bw: [B, H, W, 2] map j -> i.
      alpha1, alpha2: relative and absolute tolerance (0.01, 0.5 in the original).

    Returns:
      (occ_fw, occ_bw): float32 0/1 maps [B, H, W, 1] on the grids of image i and
      image j; no gradient flows through them.

    Mirrors ``utils.occlusion`` of DDFlow / SelFlow (same operation order:
    compare |diff|^2 with the threshold, strict ``>``).
    """
    # The original has no explicit stop_gradient (a bool cast carries none); we
    # stop the inputs too so nothing upstream is ever differentiated through here.
    flow_fw = tf.stop_gradient(_as_float32(flow_fw))
    flow_bw = tf.stop_gradient(_as_float32(flow_bw))
    _check_flows(flow_fw, flow_bw)
    bw_warped = warp(flow_bw, flow_fw)
    fw_warped = warp(flow_fw, flow_bw)
    thresh_fw = alpha1 * (_length_sq(flow_fw) + _length_sq(bw_warped)) + alpha2
    thresh_bw = alpha1 * (_length_sq(flow_bw) + _length_sq(fw_warped)) + alpha2
    occ_fw = tf.cast(_length_sq(flow_fw + bw_warped) > thresh_fw, tf.float32)
    occ_bw = tf.cast(_length_sq(flow_bw + fw_warped) > thresh_bw, tf.float32)
    return tf.stop_gradient(occ_fw), tf.stop_gradient(occ_bw)
