"""Helpers of tools/bench.py: timing, FLOP counts, device facts, a KITTI-size test tree, tables."""
from __future__ import annotations

import math
import os
import platform
import statistics
import time
from typing import Callable, List, Sequence

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")

import tensorflow as tf  # noqa: E402

from flow2stereo_tf.hardware import native_dilation_supported
from flow2stereo_tf.networks.layers import CONTEXT_CHANNELS, ESTIMATOR_CHANNELS, LEVELS, PYRAMID_CHANNELS


def median_ms(fn: Callable[[], object], repeats: int = 5, warmup: int = 2) -> float:
    """Median wall time of ``fn()`` in ms after ``warmup`` calls (results forced to host)."""
    for _ in range(warmup):
        _force(fn())
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        _force(fn())
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times)


def interleaved_ms(fns: "dict[str, Callable[[], object]]", repeats: int = 5,
                   warmup: int = 2, rewarm: "set[str]" = frozenset()) -> "dict[str, float]":
    """Median wall time (ms) of each ``fns[name]()``, timed in interleaved rounds.

    Round r times every function once, in turn, so a slow spell of a shared
    machine hits all of them alike and their ratios stay meaningful.  A function
    that raises is reported as ``float("nan")`` and left out of later rounds.
    Functions named in ``rewarm`` get one untimed call before each timed one:
    a lone conv timed between a network's many convs otherwise pays for
    rebuilding its oneDNN kernel every round (it came out 45 % low).
    """
    live = {}
    for name, fn in fns.items():
        try:
            for _ in range(warmup):
                _force(fn())
            live[name] = fn
        except Exception:  # e.g. XLA unsupported on this device
            pass
    times = {name: [] for name in live}
    for _ in range(repeats):
        for name, fn in live.items():
            if name in rewarm:
                _force(fn())
            t0 = time.perf_counter()
            _force(fn())
            times[name].append((time.perf_counter() - t0) * 1e3)
    return {name: statistics.median(times[name]) if name in times else float("nan") for name in fns}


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


def _force(x):
    for t in tf.nest.flatten(x):
        if hasattr(t, "numpy"):
            t.numpy()


def _ceil_halves(n: int, times: int) -> int:
    for _ in range(times):
        n = math.ceil(n / 2)
    return n


def pyramid_flops(height: int, width: int) -> float:
    """Multiply-adds x2 of the feature pyramid of one image."""
    total, cin = 0.0, 3
    for level in range(1, 7):
        h, w = _ceil_halves(height, level), _ceil_halves(width, level)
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
        h, w = _ceil_halves(height, level), _ceil_halves(width, level)
        c = PYRAMID_CHANNELS[level]
        cin = 81 + c + 2
        for cout in ESTIMATOR_CHANNELS:
            total += 2 * 9 * cin * cout * h * w
            cin = cout
        total += 2 * 81 * c * h * w  # cost volume
    h, w = _ceil_halves(height, 2), _ceil_halves(width, 2)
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


# The /proc/cpuinfo flags that decide which oneDNN kernels (AVX2/AVX-512/AMX, bf16) TF can use.
RELEVANT_CPU_FLAGS = ("amx_bf16", "amx_tile", "amx_int8", "avx512f", "avx512_bf16", "avx512_vnni",
                      "avx2", "fma")


def cpu_flags(path: str = "/proc/cpuinfo") -> List[str]:
    """Those of RELEVANT_CPU_FLAGS that this CPU has (in that order); [] where unknown."""
    try:
        with open(path, encoding="utf-8", errors="replace") as f:
            line = next((ln for ln in f if ln.startswith("flags")), "")
    except OSError:
        return []
    have = set(line.partition(":")[2].split())
    return [flag for flag in RELEVANT_CPU_FLAGS if flag in have]


def texture(rng, h: int, w: int):
    """uint8 [h, w, 3]: upsampled noise at several scales plus a few flat rectangles.

    PNG-compresses like a camera frame (about 0.96 MB at 375x1242), unlike pure noise.
    """
    import cv2
    import numpy as np
    img = np.zeros((h, w, 3), np.float32)
    for cell, amp in ((64, 90), (16, 50), (4, 30), (1, 12)):
        small = rng.normal(size=(h // cell + 2, w // cell + 2, 3)).astype(np.float32)
        img += amp * cv2.resize(small, (w + 2 * cell, h + 2 * cell), interpolation=cv2.INTER_CUBIC)[:h, :w]
    for _ in range(6):
        x0, y0 = rng.integers(0, w), rng.integers(0, h)
        cv2.rectangle(img, (int(x0), int(y0)), (int(x0 + rng.integers(20, 200)), int(y0 + rng.integers(20, 120))),
                      tuple(float(c) for c in rng.uniform(-120, 120, 3)), -1)
    return np.clip(img + 128, 0, 255).astype(np.uint8)


def make_multiview_tree(root: str, scenes: int, h: int = 375, w: int = 1242, seed: int = 0) -> None:
    """A KITTI multi-view training tree: ``scenes`` x 21 frames x image_2/image_3 PNGs of :func:`texture`."""
    import cv2
    import numpy as np
    rng = np.random.default_rng(seed)
    folder = os.path.join(root, "data_scene_flow_multiview", "training")
    for cam in ("image_2", "image_3"):
        os.makedirs(os.path.join(folder, cam), exist_ok=True)
    for s in range(scenes):
        for t in range(21):
            for cam in ("image_2", "image_3"):
                cv2.imwrite(os.path.join(folder, cam, f"{s:06d}_{t:02d}.png"), texture(rng, h, w))


def pipeline_rate(samples, config, batch_size: int, seconds: float, warmup: int = 3):
    """(samples/s wall clock, CPU ms per sample) of ``pipeline.train_dataset`` over ``seconds``.

    The CPU figure hardly depends on other jobs sharing the machine, the wall-clock rate
    does.  Work prefetched after the window is not counted (a small bias for short windows).
    """
    from flow2stereo_tf.data.pipeline import train_dataset
    it = iter(train_dataset(samples, config, seed=0, batch_size=batch_size))
    for _ in range(warmup):
        next(it)
    n, start, cpu = 0, time.perf_counter(), time.process_time()
    while n == 0 or time.perf_counter() - start < seconds:
        next(it)["image_1"].numpy()
        n += 1
    wall, cpu = time.perf_counter() - start, time.process_time() - cpu
    del it  # stop the prefetching threads before the caller deletes their files
    return n * batch_size / wall, 1e3 * cpu / (n * batch_size)


def device_description() -> str:
    gpus = tf.config.list_physical_devices("GPU")
    if gpus:
        try:
            details = tf.config.experimental.get_device_details(gpus[0])
            return f"GPU: {details.get('device_name', gpus[0].name)} x{len(gpus)}"
        except Exception:
            return f"GPU x{len(gpus)}"
    name = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as f:
            name = next((ln.partition(":")[2].strip() for ln in f if ln.startswith("model name")), name)
    except OSError:
        pass
    return f"CPU: {name}, {os.cpu_count()} cores"


def print_table(headers: Sequence[str], rows: List[Sequence[object]], title: str = "") -> None:
    cells = [[str(c) for c in r] for r in rows]
    widths = [max(len(h), *(len(r[i]) for r in cells)) if cells else len(h)
              for i, h in enumerate(headers)]
    if title:
        print(title)
    print("| " + " | ".join(h.ljust(w) for h, w in zip(headers, widths)) + " |")
    print("|" + "|".join("-" * (w + 2) for w in widths) + "|")
    for r in cells:
        print("| " + " | ".join(c.ljust(w) for c, w in zip(r, widths)) + " |")
