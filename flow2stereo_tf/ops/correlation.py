"""The cost volume: cosine similarity of L2-normalised features in a 9x9 window.

Mirrors the inline cost volume of ``DDFlow/network.py`` (``estimator``) and
``SelFlow/network.py:compute_cost_volume``: features are L2-normalised over
channels (``tf.nn.l2_normalize``, epsilon 1e-12 on the squared norm), 9x9 patches
of the second map are taken with zero padding (``extract_image_patches``,
padding SAME), multiplied by the first map and summed over channels (no division
by C, no activation).  Channel ``k = (dy + 4) * 9 + (dx + 4)``, dy the row offset.

Several implementations give the same numbers; they differ in speed and in
how well they export (``extract_patches`` is the original's op; ``shifted`` uses
pad + 81 static slices, which also exports to ONNX with dynamic H and W).
"""
from __future__ import annotations

import tensorflow as tf

IMPLEMENTATIONS = ("extract_patches", "shifted", "matmul")


def l2_normalize(x: tf.Tensor) -> tf.Tensor:
    """[B,H,W,C] -> the same, unit L2 norm over channels (``tf.nn.l2_normalize(x, axis=3)``).

    16-bit inputs are normalised in float32: a sum of 192 squared features overflows
    float16 (max 65504), and epsilon 1e-12 underflows both 16-bit types.
    """
    if x.dtype in (tf.float16, tf.bfloat16):
        return tf.cast(tf.math.l2_normalize(tf.cast(x, tf.float32), axis=3, epsilon=1e-12), x.dtype)
    return tf.math.l2_normalize(x, axis=3, epsilon=1e-12)


def cost_volume_extract_patches(x1: tf.Tensor, x2: tf.Tensor, max_displacement: int = 4) -> tf.Tensor:
    """[B,H,W,C] x2 -> [B,H,W,(2d+1)^2] via ``tf.image.extract_patches`` (the original's op)."""
    k = 2 * max_displacement + 1
    shape = tf.shape(x1)
    channels = x1.shape[-1] if x1.shape[-1] is not None else shape[3]
    patches = tf.image.extract_patches(x2, sizes=[1, k, k, 1], strides=[1, 1, 1, 1],
                                       rates=[1, 1, 1, 1], padding="SAME")
    patches = tf.reshape(patches, tf.stack([shape[0], shape[1], shape[2], k * k, channels]))
    return tf.reduce_sum(patches * x1[:, :, :, tf.newaxis, :], axis=-1)


def cost_volume_shifted(x1: tf.Tensor, x2: tf.Tensor, max_displacement: int = 4) -> tf.Tensor:
    """[B,H,W,C] x2 -> [B,H,W,(2d+1)^2] via zero padding and (2d+1)^2 shifted slices."""
    d = max_displacement
    padded = tf.pad(x2, [[0, 0], [d, d], [d, d], [0, 0]])
    out = []
    for dy in range(-d, d + 1):
        for dx in range(-d, d + 1):
            # Static slice bounds (negative ends) instead of ends computed from
            # tf.shape: same numbers, and a much smaller graph for ONNX export.
            window = padded[:, d + dy:(dy - d) or None, d + dx:(dx - d) or None, :]
            out.append(tf.reduce_sum(x1 * window, axis=-1))
    return tf.stack(out, axis=-1)


def cost_volume_matmul(x1: tf.Tensor, x2: tf.Tensor, max_displacement: int = 4) -> tf.Tensor:
    """[B,H,W,C] x2 -> [B,H,W,(2d+1)^2] as one batched matmul per row offset.

    For each row offset dy the (2d+1) column offsets are a banded slice of the
    row-by-row product x1[y] @ x2[y+dy]^T; computing the whole W x W product is
    wasteful for wide images, so this is only competitive for small W.
    """
    d = max_displacement
    shape = tf.shape(x1)
    height, width = shape[1], shape[2]
    padded = tf.pad(x2, [[0, 0], [d, d], [d, d], [0, 0]])
    # Column gather indices: for output column x, padded columns x .. x + 2d.
    cols = tf.range(width)[:, tf.newaxis] + tf.range(2 * d + 1)[tf.newaxis, :]  # [W, 2d+1]
    out = []
    for dy in range(-d, d + 1):
        rows = padded[:, d + dy:d + dy + height, :, :]            # [B,H,W+2d,C]
        windows = tf.gather(rows, cols, axis=2)                    # [B,H,W,2d+1,C]
        out.append(tf.squeeze(tf.matmul(windows, x1[..., tf.newaxis]), -1))  # [B,H,W,2d+1]
    return tf.concat(out, axis=-1)


_FUNCS = {
    "extract_patches": cost_volume_extract_patches,
    "shifted": cost_volume_shifted,
    "matmul": cost_volume_matmul,
}


def cost_volume(x1: tf.Tensor, x2: tf.Tensor, max_displacement: int = 4,
                normalize: bool = True, implementation: str = "extract_patches") -> tf.Tensor:
    """Correlation of ``x1`` with ``x2`` over a (2d+1)^2 window.

    Args:
      x1, x2: [B, H, W, C] feature maps (x2 already warped towards x1).
      max_displacement: d; the window is (2d+1) x (2d+1), zero padded.
      normalize: L2-normalise both inputs over channels first (the original
        always does; DDFlow does it before calling, so it passes False).
      implementation: one of ``IMPLEMENTATIONS``.

    Returns:
      [B, H, W, (2d+1)^2]; channel ``(dy + d) * (2d + 1) + (dx + d)`` holds
      ``sum_c x1[y, x, c] * x2[y + dy, x + dx, c]`` (0 outside the map).
    """
    if implementation not in _FUNCS:
        raise ValueError(f"unknown correlation implementation {implementation!r}; "
                         f"choose one of {IMPLEMENTATIONS}")
    if normalize:
        x1, x2 = l2_normalize(x1), l2_normalize(x2)
    return _FUNCS[implementation](x1, x2, max_displacement)
