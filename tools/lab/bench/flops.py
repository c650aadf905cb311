"""FLOP counts of the network, and the lone convs / matmuls that give a machine's ceilings."""
from __future__ import annotations

import math

import tensorflow as tf

from flow2stereo_tf.hardware import native_dilation_supported
from flow2stereo_tf.networks.layers import CONTEXT_CHANNELS, ESTIMATOR_CHANNELS, LEVELS, PYRAMID_CHANNELS
from tools.lab.bench.timing import median_ms

# 3x3 convs of PWCFlow at 384x1280 (batch 1): (N, H, W, C_in, C_out, dilation), so that
# "% of the conv ceiling" compares like with like, plus the ceilings row's big conv.
CEILING_ROW_CONV = (4, 96, 320, 64, 128, 1)
CEILING_CONVS = {"[1,96,320,115]->128 (level-2 estimator conv1)": (1, 96, 320, 115, 128, 1),
                 "[1,96,320,128]->128 (level-2 estimator conv2)": (1, 96, 320, 128, 128, 1),
                 "[1,96,320,128]->128 d2 (context network)": (1, 96, 320, 128, 128, 2),
                 "[4,96,320,64]->128 (ceilings row)": CEILING_ROW_CONV}


def lone_conv(n, h, w, cin, cout, dil, dtype=tf.float32):
    """(fn, flops) of one 3x3 SAME conv + bias on random [n, h, w, cin] input, a dilated one in
    the form the network's ``FusedConv2D`` uses here (native where the TF build has it)."""
    x = tf.random.uniform([n, h, w, cin], dtype=dtype)
    k = tf.random.uniform([3, 3, cin, cout], dtype=dtype)
    bias = tf.zeros([cout], dtype=dtype)
    if dil > 1 and native_dilation_supported():
        conv = lambda: tf.nn.conv2d(x, k, strides=1, padding="SAME", dilations=dil)  # noqa: E731
    else:
        conv = lambda: tf.nn.convolution(x, k, padding="SAME", dilations=dil)  # noqa: E731
    fn = tf.function(lambda: tf.nn.bias_add(conv(), bias))
    return fn, 2 * 9 * cin * cout * n * h * w


def ceiling_conv_fns(dtype=tf.float32) -> "dict[str, tuple]":
    """{name: (fn, flops)}: a :func:`lone_conv` for each of CEILING_CONVS."""
    return {name: lone_conv(*shape, dtype=dtype) for name, shape in CEILING_CONVS.items()}


def ceil_halves(n: int, times: int) -> int:
    for _ in range(times):
        n = math.ceil(n / 2)
    return n


def pyramid_flops(height: int, width: int) -> float:
    """Multiply-adds x2 of the feature pyramid of one image."""
    total, cin = 0.0, 3
    for level in range(1, 7):
        h, w = ceil_halves(height, level), ceil_halves(width, level)
        c = PYRAMID_CHANNELS[level]
        total += 2 * 9 * (cin * c + c * c) * h * w
        cin = c
    return total


def pwc_flops(height: int, width: int, pairs: int = 1) -> float:
    """Multiply-adds x2 of one DDFlow PWCFlow forward (convs + cost volume) for ``pairs`` pairs.

    The pyramid is counted for 2 images per pair (as a two-image call runs it).
    """
    total = 2 * pyramid_flops(height, width)  # two images
    for level in LEVELS:
        h, w = ceil_halves(height, level), ceil_halves(width, level)
        c = PYRAMID_CHANNELS[level]
        cin = 81 + c + 2
        for cout in ESTIMATOR_CHANNELS:
            total += 2 * 9 * cin * cout * h * w
            cin = cout
        total += 2 * 81 * c * h * w  # cost volume
    h, w = ceil_halves(height, 2), ceil_halves(width, 2)
    cin = 34
    for cout in CONTEXT_CHANNELS:
        total += 2 * 9 * cin * cout * h * w
        cin = cout
    return total * pairs


def conv_ceiling_gflops(dtype=tf.float32, repeats: int = 5) -> float:
    """Throughput of one big 3x3 SAME conv [4,96,320,64] -> 128 (the machine's conv ceiling)."""
    fn, flops = lone_conv(*CEILING_ROW_CONV, dtype=dtype)
    return flops / (median_ms(fn, repeats) * 1e-3) / 1e9


def matmul_ceiling_gflops(dtype=tf.float32, n: int = 2048, repeats: int = 5) -> float:
    a = tf.random.uniform([n, n], dtype=dtype)
    b = tf.random.uniform([n, n], dtype=dtype)
    f = tf.function(lambda: tf.matmul(a, b))
    ms = median_ms(f, repeats)
    return 2 * n ** 3 / (ms * 1e-3) / 1e9


def shared_pyramid_flop_bound(h: int, w: int) -> float:
    """FLOPs of 12 pair calls / FLOPs of 4 pyramids + 12 estimator passes.

    The pyramid is ~8 % of a pair's FLOPs (two images), so computing each view's
    pyramid once saves at most ~7 % of the work; more speed-up than this can only
    come from larger batches running at higher efficiency, not from less work.
    """
    pair = pwc_flops(h, w)
    pyramid = pyramid_flops(h, w)
    return 12 * pair / (4 * pyramid + 12 * (pair - 2 * pyramid))
