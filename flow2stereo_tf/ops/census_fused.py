"""The census distance of two grey images, each way one XLA-fused pass (``[loss] census_kernel = xla``).

``census_distance_to_grey`` runs the census chain as TensorFlow ops: every step (the 1 -> 49
conv, the ternary map, the difference, the soft Hamming ratio, and a dozen more in the
backward) is a memory-bound pass over a [B, H, W, 49] tensor, and three such tensors are kept
for the backward.  Here the whole distance is computed from the two [B, H, W, 1] grey images
inside one ``jit_compile`` function, which XLA fuses into one loop that never writes a
49-channel tensor; the backward recomputes the ternary maps from the same two images (in
registers) and writes one 49-channel tensor, the per-neighbour gradient, which a second fused
loop sums back onto the pixels (the adjoint of the neighbour shifts).  Nothing but the two
grey images is kept for the backward.

The numbers are those of ``soft_hamming(census_transform_grey(a), census_transform_grey(b))``
up to the order of the 49-term sum (the tests compare both with a float64 numpy census and
its central differences).  XLA compiles once per input shape (about a second at training
sizes), so it is chosen for training only, per machine kind (``hardware.AUTO``).
"""
from __future__ import annotations

import functools
from typing import List

import tensorflow as tf

from flow2stereo_tf.ops.census import HAMMING_EPS, TERNARY_EPS, _check_rank4


def _neighbours(grey: tf.Tensor, r: int) -> List[tf.Tensor]:
    """[B,H,W,1] -> (2r+1)^2 planes grey(p + o_n), zero outside the image, o_n row-major."""
    size = 2 * r + 1
    height, width = tf.shape(grey)[1], tf.shape(grey)[2]
    padded = tf.pad(grey, [[0, 0], [r, r], [r, r], [0, 0]])
    return [padded[:, n // size:n // size + height, n % size:n % size + width] for n in range(size * size)]


def _ternary(d: tf.Tensor) -> tf.Tensor:
    return d / tf.sqrt(TERNARY_EPS + tf.square(d))


def _distance(reference: tf.Tensor, grey: tf.Tensor, r: int) -> tf.Tensor:
    """[B,H,W,1]: sum_n h(t_n(grey) - t_n(reference)), h(x) = x^2 / (0.1 + x^2)."""
    terms = []
    for nb_ref, nb in zip(_neighbours(reference, r), _neighbours(grey, r)):
        q = tf.square(_ternary(nb - grey) - _ternary(nb_ref - reference))
        terms.append(q / (HAMMING_EPS + q))
    return tf.add_n(terms)


def _neighbour_gradient(reference: tf.Tensor, grey: tf.Tensor, upstream: tf.Tensor, r: int) -> tf.Tensor:
    """[B,H,W,K]: d(upstream . distance) / d(d_n), d_n = grey(p + o_n) - grey(p)."""
    d = tf.concat(_neighbours(grey, r), axis=3) - grey
    d_ref = tf.concat(_neighbours(reference, r), axis=3) - reference
    root = tf.sqrt(TERNARY_EPS + tf.square(d))
    diff = d / root - _ternary(d_ref)
    q = tf.square(diff)
    # d h/d diff = 2 * 0.1 * diff / (0.1 + q)^2;  d t/d d = 0.81 / (0.81 + d^2)^(3/2)
    return upstream * (2.0 * HAMMING_EPS) * diff / tf.square(HAMMING_EPS + q) * (TERNARY_EPS / (root * root * root))


def _pixel_gradient(grad_d: tf.Tensor, r: int) -> tf.Tensor:
    """[B,H,W,K] -> [B,H,W,1]: d_n(p) = grey(p + o_n) - grey(p) sends grad_d_n(p - o_n) to p and
    -grad_d_n(p) to p itself."""
    size = 2 * r + 1
    height, width = tf.shape(grad_d)[1], tf.shape(grad_d)[2]
    padded = tf.pad(grad_d, [[0, 0], [r, r], [r, r], [0, 0]])
    shifted = [padded[:, 2 * r - n // size:2 * r - n // size + height,
                      2 * r - n % size:2 * r - n % size + width, n:n + 1] for n in range(size * size)]
    return tf.add_n(shifted) - tf.reduce_sum(grad_d, axis=3, keepdims=True)


@functools.lru_cache(maxsize=None)
def _compiled(r: int):
    """(forward, gradient) XLA functions for radius ``r``.  The gradient is two fused loops,
    not one: fused into one, XLA recomputes the per-neighbour gradient for each of the 49
    shifted reads of it."""
    forward = tf.function(lambda a, b: _distance(a, b, r), jit_compile=True, autograph=False)
    neighbour_grad = tf.function(lambda a, b, u: _neighbour_gradient(a, b, u, r),
                                 jit_compile=True, autograph=False)
    pixel_grad = tf.function(lambda g: _pixel_gradient(g, r), jit_compile=True, autograph=False)
    return forward, lambda a, b, u: pixel_grad(neighbour_grad(a, b, u))


def census_distance_fused(grey_reference: tf.Tensor, grey: tf.Tensor, max_distance: int = 3) -> tf.Tensor:
    """Soft Hamming distance of the census transforms of two grey images, XLA-fused.

    Args:
      grey_reference: [B, H, W, 1] ``grey_levels`` (0..255) of the reference image.
      grey: [B, H, W, 1] ``grey_levels`` of the (warped) target image.
      max_distance: census radius r (7x7 neighbourhood for 3).

    Returns:
      [B, H, W, 1] ``soft_hamming(census_transform_grey(grey_reference), census_transform_grey(grey))``;
      gradients reach both inputs (the distance is symmetric in them, so one backward serves
      both; an input without a gradient consumer is pruned from the graph).
    """
    grey_reference = tf.convert_to_tensor(grey_reference, tf.float32)
    grey = tf.convert_to_tensor(grey, tf.float32)
    _check_rank4(grey_reference, "grey_reference", 1)
    _check_rank4(grey, "grey", 1)
    forward, gradient = _compiled(int(max_distance))

    @tf.custom_gradient
    def distance(a, b):
        def grad(upstream):
            return gradient(b, a, upstream), gradient(a, b, upstream)
        return forward(a, b), grad

    return distance(grey_reference, grey)
