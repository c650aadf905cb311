"""Backward bilinear warping with the exact quirks of the original ``tf_warp``.

Mirrors ``tf_warp`` in ``DDFlow/warp.py`` (identical in SelFlow).  The trained
TF1 weights have seen these quirks, so we reproduce them rather than "fix" them:

1. the sample position ``s = p + w(p)`` is cast to int32, i.e. **truncated toward
   zero** (not floored); the other corner is ``x0 + 1``;
2. both corners are **clipped** to ``[0, W-1]`` (``[0, H-1]`` for y);
3. the bilinear weights are computed from the **clipped** integer corners.

Consequences: a sample with ``s_x >= W-1`` or ``s_x <= -1`` (same for y) gives 0
up to rounding (the weights cancel), so even at zero flow the last row and last
column of the output are 0; for ``-1 < s < 0`` truncation gives corners 0 and 1,
i.e. linear extrapolation.  Gradients reach the flow through the weights (the
integer corners carry none) and reach the image through the gather.
"""
from __future__ import annotations

import tensorflow as tf


def warp(image: tf.Tensor, flow: tf.Tensor) -> tf.Tensor:
    """Sample ``image`` at ``p + flow(p)``: ``out(p) = image(p + flow(p))``.

    Args:
      image: [B, H, W, C] float tensor (an image, features or another flow).
      flow: [B, H, W, 2] float tensor, (u, v) = (x right, y down) in pixels.

    Returns:
      [B, H, W, C] tensor, the same dtype as ``image``.

    Mirrors: ``warp.tf_warp(img, flow, H, W)`` of DDFlow / SelFlow.
    """
    image = tf.convert_to_tensor(image)
    # Sample positions need float32 even for bf16/fp16 images: an 8-bit mantissa
    # cannot address pixel 1000 to better than 4 px.
    coord_dtype = tf.float32 if image.dtype in (tf.bfloat16, tf.float16) else image.dtype
    flow = tf.cast(flow, coord_dtype)
    shape = tf.shape(image)
    batch, height, width, channels = shape[0], shape[1], shape[2], shape[3]

    grid_x = tf.cast(tf.range(width), coord_dtype)[tf.newaxis, tf.newaxis, :]
    grid_y = tf.cast(tf.range(height), coord_dtype)[tf.newaxis, :, tf.newaxis]
    x = grid_x + flow[..., 0]
    y = grid_y + flow[..., 1]

    # int32 cast truncates toward zero: deliberately not tf.floor (TF1 quirk 1).
    x0 = tf.cast(x, tf.int32)
    y0 = tf.cast(y, tf.int32)
    x1 = x0 + 1
    y1 = y0 + 1
    # Clip, then compute the weights from the clipped corners (quirks 2 and 3).
    x0 = tf.clip_by_value(x0, 0, width - 1)
    x1 = tf.clip_by_value(x1, 0, width - 1)
    y0 = tf.clip_by_value(y0, 0, height - 1)
    y1 = tf.clip_by_value(y1, 0, height - 1)

    flat = tf.reshape(image, [-1, channels])
    base = (tf.range(batch) * height * width)[:, tf.newaxis, tf.newaxis]

    def gather(yi, xi):
        return tf.gather(flat, base + yi * width + xi)

    x0f, x1f = tf.cast(x0, coord_dtype), tf.cast(x1, coord_dtype)
    y0f, y1f = tf.cast(y0, coord_dtype), tf.cast(y1, coord_dtype)
    weight = lambda w: tf.cast(w, image.dtype)[..., tf.newaxis]
    wa = weight((x1f - x) * (y1f - y))
    wb = weight((x1f - x) * (y - y0f))
    wc = weight((x - x0f) * (y1f - y))
    wd = weight((x - x0f) * (y - y0f))
    return tf.add_n([wa * gather(y0, x0), wb * gather(y1, x0),
                     wc * gather(y0, x1), wd * gather(y1, x1)])
