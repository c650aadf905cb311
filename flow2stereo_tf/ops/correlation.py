"""The cost volume: cosine similarity of L2-normalised features in a 9x9 window.

Mirrors the inline cost volume of ``DDFlow/network.py`` (``estimator``) and
``SelFlow/network.py:compute_cost_volume``: features are L2-normalised over
channels (``tf.nn.l2_normalize``, epsilon 1e-12 on the squared norm), 9x9 patches
of the second map are taken with zero padding (``extract_image_patches``,
padding SAME), multiplied by the first map and summed over channels (no division
by C, no activation).  Channel ``k = (dy + 4) * 9 + (dx + 4)``, dy the row offset.

Several implementations give the same numbers; they differ in speed and in
how well they export (``extract_patches`` is the original's op; ``shifted`` uses
pad + 81 static slices, which also exports to ONNX with dynamic H and W;
``matmul`` computes the window as tiled GEMMs, the fastest on CPU in fp32 and bf16).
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


MATMUL_TILE = 32  # columns per tile; 16, 24 and 48 were within 20 % of 32 at levels 2-4


def cost_volume_matmul(x1: tf.Tensor, x2: tf.Tensor, max_displacement: int = 4,
                       tile: int = MATMUL_TILE) -> tf.Tensor:
    """[B,H,W,C] x2 -> [B,H,W,(2d+1)^2] as batched matmuls over tiles of ``tile`` columns.

    For each row offset dy, a tile of ``tile`` pixels of x1 ([tile, C]) is
    multiplied with the ``tile + 2d`` padded x2 columns it can reach
    ([tile + 2d, C]); the (2d+1) column offsets of output pixel i are the
    entries (i, i + dx + d) of that [tile, tile + 2d] product, a band read out
    with the pad-and-reshape skew trick (row i of the product, shifted left by i).
    The matmul does (tile + 2d) / (2d + 1) times the necessary multiply-adds but
    runs as a GEMM (AMX for bfloat16), where the sliced forms are memory-bound
    elementwise passes; the numbers are the same up to summation order.

    The gradient is written out (:func:`_matmul_backward`): the same GEMMs transposed and
    the skew undone by the inverse reshape.  Autodiff of the 9 overlapping row slices of
    the windows went through StridedSliceGrad, which materialises a zero tensor of the
    whole window stack per slice and took about a third of the network's training step.
    """
    d = max_displacement
    tile = max(tile, 2 * d)  # a tile's 2d extra columns come from the next tile

    @tf.custom_gradient
    def run(a, b):
        out, x1_tiles, windows = _matmul_forward(a, b, d, tile)

        def grad(upstream):
            return _matmul_backward(tf.cast(upstream, out.dtype), x1_tiles, windows, tf.shape(a),
                                    d, tile)
        return out, grad

    return run(x1, x2)


def _matmul_forward(x1, x2, d: int, tile: int):
    """The cost volume of :func:`cost_volume_matmul` and the tiles its gradient needs."""
    k = 2 * d + 1
    shape = tf.shape(x1)
    batch, height, width = shape[0], shape[1], shape[2]
    channels = x1.shape[-1] if x1.shape[-1] is not None else shape[3]
    tiles = (width + tile - 1) // tile
    padded_width = tiles * tile
    x1_tiles = tf.reshape(tf.pad(x1, [[0, 0], [0, 0], [0, padded_width - width], [0, 0]]),
                          tf.stack([batch, height, tiles, tile, channels]))
    # d zero columns on the left; on the right enough for the last tile's 2d extra columns.
    x2_padded = tf.pad(x2, [[0, 0], [d, d], [d, padded_width - width + tile - d], [0, 0]])
    tiled_shape = tf.stack([batch, height + 2 * d, tiles, tile, channels])
    head = tf.reshape(x2_padded[:, :, :padded_width], tiled_shape)
    tail = tf.reshape(x2_padded[:, :, tile:padded_width + tile], tiled_shape)[:, :, :, :2 * d]
    windows = tf.concat([head, tail], axis=3)                       # [B,H+2d,T,tile+2d,C]
    out = []
    for dy in range(k):
        product = tf.matmul(x1_tiles, windows[:, dy:dy + height], transpose_b=True)
        # Band (i, i + j), j < k: flatten, pad by one row, view rows as tile + 2d + 1 long.
        flat = tf.reshape(product, tf.stack([batch, height, tiles, tile * (tile + 2 * d)]))
        flat = tf.pad(flat, [[0, 0], [0, 0], [0, 0], [0, tile]])
        band = tf.reshape(flat, tf.stack([batch, height, tiles, tile, tile + 2 * d + 1]))[..., :k]
        out.append(tf.reshape(band, tf.stack([batch, height, padded_width, k]))[:, :, :width])
    return tf.concat(out, axis=-1), x1_tiles, windows


def _matmul_backward(upstream, x1_tiles, windows, shape, d: int, tile: int):
    """(dL/dx1, dL/dx2) of :func:`cost_volume_matmul` from dL/dout [B,H,W,(2d+1)^2].

    Per row offset dy the band of dL/dout is skewed back into the [tile, tile + 2d] product
    gradient P (the forward's reshape trick run backwards: pad each row to tile + 2d + 1,
    flatten, drop the last ``tile`` entries), then dx1 += P windows and
    dwindows[dy:dy+H] += P^T x1 (a zero pad, not a slice gradient).  The windows' head and
    tail columns are folded back onto the padded x2, whose border is cropped.
    """
    k = 2 * d + 1
    batch, height, width = shape[0], shape[1], shape[2]
    tiles, channels = tf.shape(x1_tiles)[2], tf.shape(x1_tiles)[4]
    padded_width = tiles * tile
    bands = tf.split(upstream, k, axis=-1)                          # k x [B,H,W,k]
    d_x1_tiles, d_windows = None, None
    for dy in range(k):
        band = tf.pad(bands[dy], [[0, 0], [0, 0], [0, padded_width - width], [0, tile + 2 * d + 1 - k]])
        flat = tf.reshape(band, tf.stack([batch, height, tiles, tile * (tile + 2 * d + 1)]))
        p = tf.reshape(flat[..., :tile * (tile + 2 * d)],
                       tf.stack([batch, height, tiles, tile, tile + 2 * d]))
        term = tf.matmul(p, windows[:, dy:dy + height])             # [B,H,T,tile,C]
        d_x1_tiles = term if d_x1_tiles is None else d_x1_tiles + term
        back = tf.pad(tf.matmul(p, x1_tiles, transpose_a=True),     # [B,H,T,tile+2d,C]
                      [[0, 0], [dy, 2 * d - dy], [0, 0], [0, 0], [0, 0]])
        d_windows = back if d_windows is None else d_windows + back
    rows = height + 2 * d
    flat_shape = tf.stack([batch, rows, padded_width, channels])
    d_head = tf.reshape(d_windows[:, :, :, :tile], flat_shape)
    d_tail = tf.reshape(tf.pad(d_windows[:, :, :, tile:], [[0, 0], [0, 0], [0, 0], [0, tile - 2 * d], [0, 0]]),
                        flat_shape)
    d_x2_padded = (tf.pad(d_head, [[0, 0], [0, 0], [0, tile], [0, 0]])
                   + tf.pad(d_tail, [[0, 0], [0, 0], [tile, 0], [0, 0]]))
    d_x2 = d_x2_padded[:, d:d + height, d:d + width]
    d_x1 = tf.reshape(d_x1_tiles, tf.stack([batch, height, padded_width, channels]))[:, :, :width]
    return d_x1, d_x2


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
