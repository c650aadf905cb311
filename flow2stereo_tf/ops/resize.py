"""Flow resizing as the original ``flow_resize`` does it."""
from __future__ import annotations

from typing import Sequence, Union

import tensorflow as tf


def resize_align_corners(x: tf.Tensor, size, method: str = "bilinear") -> tf.Tensor:
    """Resize [B,H,W,C] to ``size`` = (h, w) with ``align_corners=True``.

    TF2's ``tf.image.resize`` has no align_corners; the TF1 kernels are still
    available through ``tf.compat.v1`` and are what the original code used
    (``tf.image.resize_images(..., align_corners=True)``; method 0 = bilinear,
    method 1 = nearest neighbour).
    """
    size = tf.convert_to_tensor(size, dtype=tf.int32)
    # The raw ops are the kernels behind tf.compat.v1.image.resize_* (no deprecation noise).
    if method == "bilinear":
        return tf.raw_ops.ResizeBilinear(images=x, size=size, align_corners=True,
                                         half_pixel_centers=False)
    if method == "nearest":
        return tf.raw_ops.ResizeNearestNeighbor(images=x, size=size, align_corners=True,
                                                half_pixel_centers=False)
    raise ValueError(f"unknown resize method {method!r} (bilinear or nearest)")


def flow_resize(flow: tf.Tensor, size: Union[Sequence[int], tf.Tensor],
                method: str = "bilinear", scale: bool = True) -> tf.Tensor:
    """Resize a flow field and rescale its vectors to the new pixel grid.

    Args:
      flow: [B, H, W, 2] flow, (u, v) in pixels of the input grid.
      size: (h, w) output size (Python ints or an int tensor).
      method: "bilinear" (method 0 of the original) or "nearest" (method 1).
      scale: multiply u by w / W and v by h / H (``is_scale=True``).

    Returns:
      [B, h, w, 2] flow in pixels of the output grid.

    Mirrors ``data_augmentation.flow_resize`` (SelFlow; same in DDFlow): resize
    with align_corners, then scale by the plain size ratios out/in taken from the
    actual tensor shapes - *not* (out - 1) / (in - 1).
    """
    flow = tf.convert_to_tensor(flow)
    out = resize_align_corners(flow, size, method)
    if not scale:
        return out
    in_shape = tf.shape(flow)
    size = tf.cast(tf.convert_to_tensor(size), flow.dtype)
    ratio_h = size[0] / tf.cast(in_shape[1], flow.dtype)
    ratio_w = size[1] / tf.cast(in_shape[2], flow.dtype)
    return out * tf.stack([ratio_w, ratio_h])
