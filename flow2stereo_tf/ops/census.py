"""Census (ternary) transform, soft Hamming distance and the census border mask.

Mirrors the inner functions of ``DDFlowModel.census_loss`` (``_ternary_transform``,
``_hamming_distance``) and ``DDFlowModel.create_mask`` of DDFlow
(``ddflow_model.py``), which SelFlow and Flow2Stereo reuse:

1. grey = ``tf.image.rgb_to_grayscale(image) * 255`` (weights 0.2989 / 0.5870 /
   0.1140) on RGB images in [0, 1];
2. the 7x7 neighbourhood (``max_distance`` 3) is gathered by a conv with a
   49-channel identity kernel and ``SAME`` zero padding (channel k = row-major
   offset (dy+3)*7 + (dx+3));
3. ternary value t = (n - c) / sqrt(0.81 + (n - c)^2) per neighbour n, centre c;
4. soft Hamming distance = sum over the 49 channels of dt^2 / (0.1 + dt^2);
5. the loss masks out a 3-px frame, where the zero padding makes t depend on the
   absolute brightness.

The census loss itself (psi of the distance under the masks) lives in
:mod:`flow2stereo_tf.losses`.
"""
from __future__ import annotations

from typing import Sequence, Union

import numpy as np
import tensorflow as tf

from flow2stereo_tf.errors import ShapeError

# Constants of the original code (ddflow_model.py: census_loss).
TERNARY_EPS = 0.81
HAMMING_EPS = 0.1


def _check_rank4(x: tf.Tensor, name: str, channels: int = None) -> None:
    if x.shape.rank is not None and x.shape.rank != 4:
        raise ShapeError(f"{name} must be [B,H,W,C], got shape {x.shape}")
    if channels is not None and x.shape.rank == 4 and x.shape[-1] is not None \
            and x.shape[-1] != channels:
        raise ShapeError(f"{name} must have {channels} channels, got shape {x.shape}")


def _identity_kernel(patch_size: int) -> np.ndarray:
    """[k, k, 1, k*k] kernel whose output channel n copies neighbour n (row-major)."""
    n = patch_size * patch_size
    return np.eye(n, dtype=np.float32).reshape((patch_size, patch_size, 1, n))


def grey_levels(image: tf.Tensor) -> tf.Tensor:
    """[B, H, W, 3] RGB in [0, 1] -> [B, H, W, 1] grey levels 0..255 (step 1 above).

    Linear with no offset, so it commutes with any linear resampling: warping the grey
    levels is warping the RGB image and then taking its grey levels (what the loss does
    with a third of the warp's work).
    """
    image = tf.convert_to_tensor(image, tf.float32)
    _check_rank4(image, "image", 3)
    return tf.image.rgb_to_grayscale(image) * 255.0


def census_transform(image: tf.Tensor, max_distance: int = 3) -> tf.Tensor:
    """Soft ternary census transform of an RGB image.

    Args:
      image: [B, H, W, 3] RGB in [0, 1].
      max_distance: neighbourhood radius r; the patch is (2r+1) x (2r+1).

    Returns:
      [B, H, W, (2r+1)^2] ternary values t = d / sqrt(0.81 + d^2), d = neighbour
      minus centre in grey levels 0..255; zero padding outside the image.

    Mirrors ``_ternary_transform`` inside ``DDFlowModel.census_loss``.
    """
    return census_transform_grey(grey_levels(image), max_distance)


def census_transform_grey(grey: tf.Tensor, max_distance: int = 3) -> tf.Tensor:
    """:func:`census_transform` of an image given by its [B, H, W, 1] ``grey_levels``."""
    grey = tf.convert_to_tensor(grey, tf.float32)
    _check_rank4(grey, "grey", 1)
    patch_size = 2 * int(max_distance) + 1
    kernel = tf.constant(_identity_kernel(patch_size))
    patches = tf.nn.conv2d(grey, kernel, strides=1, padding="SAME")
    transf = patches - grey
    return transf / tf.sqrt(TERNARY_EPS + tf.square(transf))


def soft_hamming(t1: tf.Tensor, t2: tf.Tensor) -> tf.Tensor:
    """Soft Hamming distance of two ternary transforms.

    Args:
      t1, t2: [B, H, W, K] outputs of :func:`census_transform`.

    Returns:
      [B, H, W, 1] sum_k (t1 - t2)^2 / (0.1 + (t1 - t2)^2).

    Mirrors ``_hamming_distance`` inside ``DDFlowModel.census_loss``.
    """
    dist = tf.square(t1 - t2)
    return tf.reduce_sum(dist / (HAMMING_EPS + dist), axis=3, keepdims=True)


def _difference_kernel(patch_size: int) -> np.ndarray:
    """[k, k, 1, k*k] kernel whose output channel n is neighbour n minus the centre."""
    kernel = _identity_kernel(patch_size)
    kernel[patch_size // 2, patch_size // 2, 0, :] -= 1.0
    return kernel


def _neighbour_sum_adjoint(grad: tf.Tensor, max_distance: int) -> tf.Tensor:
    """Adjoint of the identity-kernel conv: [B,H,W,K] -> [B,H,W,1], out(p) = sum_n grad_n(p - o_n).

    Channel n was the neighbour at offset o_n, so its gradient flows back to p + o_n.  Each
    channel is a contiguous plane after one transpose, and the planes are summed with
    shifted slices: memory-bound passes, where oneDNN's transposed 49 -> 1 conv is not.
    """
    r = int(max_distance)
    size = 2 * r + 1
    height, width = tf.shape(grad)[1], tf.shape(grad)[2]
    planes = tf.pad(tf.transpose(grad, [3, 0, 1, 2]), [[0, 0], [0, 0], [r, r], [r, r]])
    shifted = [planes[n, :, 2 * r - n // size:2 * r - n // size + height,
                      2 * r - n % size:2 * r - n % size + width]
               for n in range(size * size)]
    return tf.add_n(shifted)[..., tf.newaxis]


def census_distance_to(t_reference: tf.Tensor, image: tf.Tensor, max_distance: int = 3) -> tf.Tensor:
    """``soft_hamming(t_reference, census_transform(image))``: ``census_distance_to_grey`` of
    the RGB ``image``'s grey levels ([B, H, W, 3] in [0, 1]; returns [B, H, W, 1])."""
    return census_distance_to_grey(t_reference, grey_levels(image), max_distance)


def census_distance_to_grey(t_reference: tf.Tensor, grey: tf.Tensor, max_distance: int = 3
                            ) -> tf.Tensor:
    """The census distance of ``t_reference`` to an image given by its grey levels, with a
    hand-written gradient.

    The photometric loss compares each warped target image with a reference view whose
    census map is computed once; only ``grey`` (the warped image) carries a gradient in
    training.  Autodiff of the census chain runs oneDNN's backward of a 1 -> 49 channel conv,
    a broadcast reduction and a dozen elementwise passes over [B,H,W,49]; this backward uses
    the closed-form derivatives and keeps only sqrt(0.81 + d^2), t - t_ref and q for it (the
    census part of a 12 x 128x384 step: 185 ms against 430 ms; the whole step:
    ``stage1_census_speedup`` of tools/bench.py).

    Args:
      t_reference: [B, H, W, K] ``census_transform`` of the reference image.
      grey: [B, H, W, 1] ``grey_levels`` (0..255) of the warped target image.

    Returns:
      [B, H, W, 1] the same numbers as ``census_distance`` up to rounding; gradients
      reach both inputs: d out/d q = 0.1 / (0.1 + q)^2 with q = (t - t_ref)^2, and
      d t/d d = 0.81 / (0.81 + d^2)^(3/2).
    """
    grey = tf.convert_to_tensor(grey, tf.float32)
    _check_rank4(grey, "grey", 1)
    patch_size = 2 * int(max_distance) + 1
    kernel = tf.constant(_difference_kernel(patch_size))

    @tf.custom_gradient
    def distance(t_ref, intensities):
        # Neighbour minus centre in one conv: the same numbers as patches - centre (two
        # non-zero terms per output, one rounding).
        d = tf.nn.conv2d(intensities, kernel, strides=1, padding="SAME")
        root = tf.sqrt(TERNARY_EPS + tf.square(d))
        diff = d / root - t_ref
        q = tf.square(diff)
        out = tf.reduce_sum(q / (HAMMING_EPS + q), axis=3, keepdims=True)

        def grad(upstream):
            # The backward reuses the forward's sqrt(0.81 + d^2), t - t_ref and q.
            grad_t = upstream * (2.0 * HAMMING_EPS) * diff / tf.square(HAMMING_EPS + q)
            grad_d = grad_t * (TERNARY_EPS / (root * root * root))
            grad_intensities = (_neighbour_sum_adjoint(grad_d, max_distance)
                                - tf.reduce_sum(grad_d, axis=3, keepdims=True))
            return -grad_t, grad_intensities

        return out, grad

    return distance(tf.convert_to_tensor(t_reference, tf.float32), grey)


def census_distance(image1: tf.Tensor, image2: tf.Tensor, max_distance: int = 3) -> tf.Tensor:
    """[B,H,W,1] soft Hamming distance between the census transforms of two RGB images.

    This is the ``dist`` map that ``DDFlowModel.census_loss`` hands to
    ``abs_robust_loss`` (image2 is usually the warped target image).
    """
    return soft_hamming(census_transform(image1, max_distance),
                        census_transform(image2, max_distance))


def border_mask(shape_or_like: Union[tf.Tensor, Sequence[int]], width: int = 3) -> tf.Tensor:
    """[B, H, W, 1] float mask: 0 on a ``width``-px frame, 1 inside; no gradient.

    Args:
      shape_or_like: a [B, H, W, ...] tensor whose first three dims are used, or
        a shape (B, H, W[, C]).
      width: frame width in pixels (``max_distance`` of the census loss).

    Mirrors ``DDFlowModel.create_mask(tensor, [[w, w], [w, w]])``.
    """
    if isinstance(shape_or_like, (tuple, list)):
        if len(shape_or_like) < 3:
            raise ShapeError(f"border_mask needs (B, H, W[, C]), got {shape_or_like}")
        batch, height, width_px = (int(s) for s in shape_or_like[:3])
    else:
        like = tf.convert_to_tensor(shape_or_like)
        _check_rank4(like, "shape_or_like")
        shape = tf.shape(like)
        batch, height, width_px = shape[0], shape[1], shape[2]
    inner = tf.ones(tf.stack([height - 2 * width, width_px - 2 * width]), tf.float32)
    mask2d = tf.pad(inner, [[width, width], [width, width]])
    mask = tf.tile(mask2d[tf.newaxis, :, :, tf.newaxis], tf.stack([batch, 1, 1, 1]))
    return tf.stop_gradient(mask)
