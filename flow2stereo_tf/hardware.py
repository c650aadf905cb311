"""What this machine is, and the compute settings that are fastest on it (``auto`` in the config).

``[train] precision = auto`` and ``[train] jit_compile = auto`` (the defaults) resolve here, once
per run, from CPU features; the rule is a table of measurements, not a guess (docs/performance.md):

==========================  ==========================  ===================================
machine                     precision                   jit_compile (XLA)
==========================  ==========================  ===================================
CPU with AMX (amx_bf16)     inference: mixed_bfloat16   off: the 64x192 fp32 stage-1 step
                            (384x1280 forward 2.7x      is 1.22x slower with XLA than the
                            faster, EPE unchanged);     plain graph since the cost volume's
                            training: float32 (below)   gradient is written out (it was
                                                        0.93x before); bf16: off (slower)
CPU without AMX             float32 (bf16 was 0.93x:    off (training step not measured
                            emulated, slower)           there since; forward 1.09x with XLA)
GPU                         float32 (not measured       off (not measured here)
                            here; set mixed_float16
                            by hand)
==========================  ==========================  ===================================

Dilated convs (the context network) run natively where this TF build can differentiate them
(oneDNN, cuDNN: :func:`native_dilation_supported`), else as SpaceToBatch + Conv2D.

Where ``auto`` applies: training (``[train] precision`` / ``jit_compile``), ``flow2stereo predict``
(``--precision auto``, the default) and ``load_model(path, precision="auto")``.  ``flow2stereo
export`` bakes float32 into a SavedModel unless told otherwise (``--precision``), since the
server may be another machine; its ``assets/serving.json`` lists the recommended precision per
kind of server.

XLA compiles for 17-30 s more than the plain graph, which short runs and tests never win back.

Training stays float32 under ``auto`` on every machine: a mixed_bfloat16 teacher did not learn.
Same recipe, seed and 300 steps on the synthetic world (AMX Xeon): float32 reached flow EPE-noc
2.75 and D1-all 27.9 %, mixed_bfloat16 stayed at the zero-flow solution (3.87 and 64.8 %),
although its steps were 1.57x faster (docs/reproduction.md).  Continued from a float32 warm
teacher, a mixed_bfloat16 L_p branch did learn (flow EPE-noc 1.418 against 1.403-1.433 for three
float32 seeds), so bf16 training is available by setting ``precision = mixed_bfloat16``, best
from a warm checkpoint.

Nothing here reads global flags; :func:`cpu_flags` reads ``/proc/cpuinfo`` (empty elsewhere).
"""
from __future__ import annotations

import functools
import platform
from typing import FrozenSet, Tuple

PRECISIONS = ("float32", "mixed_bfloat16", "mixed_float16")
FLAGS_OF_INTEREST = ("amx_bf16", "amx_tile", "amx_int8", "avx512f", "avx512_bf16",
                     "avx512_vnni", "avx2", "fma")


@functools.lru_cache(maxsize=1)
def cpu_flags() -> FrozenSet[str]:
    """The CPU feature flags of this machine (Linux ``/proc/cpuinfo``; empty if unreadable)."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("flags"):
                    return frozenset(line.split(":", 1)[1].split())
    except OSError:
        pass
    return frozenset()


def cpu_name() -> str:
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def has_amx() -> bool:
    return "amx_bf16" in cpu_flags()


def has_gpu() -> bool:
    import tensorflow as tf  # only when a setting is "auto"
    return bool(tf.config.list_physical_devices("GPU"))


@functools.lru_cache(maxsize=1)
def native_dilation_supported() -> bool:
    """Whether a dilated conv and its gradients run natively here (one tiny probe, cached).

    TF's oneDNN CPU kernels (x86 Linux, the default) and cuDNN do; TF's plain CPU kernels
    (``TF_ENABLE_ONEDNN_OPTS=0``, most non-x86 builds) refuse the backward pass with
    "Current CPU implementations do not yet support dilation rates larger than 1".
    """
    import tensorflow as tf
    # The first call often comes from a layer being traced into a tf.function: init_scope
    # runs the probe eagerly, so it really executes (a graph would defer the error) and
    # its conv does not land in the caller's graph.  init_scope also pauses gradient
    # tapes, so the backward kernels are called directly.
    with tf.init_scope():
        x = tf.zeros([1, 5, 5, 1])
        kernel = tf.zeros([3, 3, 1, 1])
        dilations = [1, 2, 2, 1]
        try:
            y = tf.nn.conv2d(x, kernel, strides=1, padding="SAME", dilations=2)
            tf.raw_ops.Conv2DBackpropInput(input_sizes=tf.shape(x), filter=kernel,
                                           out_backprop=y, strides=[1, 1, 1, 1],
                                           padding="SAME", dilations=dilations)
            tf.raw_ops.Conv2DBackpropFilter(input=x, filter_sizes=tf.shape(kernel),
                                            out_backprop=y, strides=[1, 1, 1, 1],
                                            padding="SAME", dilations=dilations)
            return True
        except (tf.errors.InvalidArgumentError, tf.errors.UnimplementedError):
            return False


def describe() -> str:
    """One line naming the CPU and the flags that decide the settings, for logs and benchmarks."""
    flags = [f for f in FLAGS_OF_INTEREST if f in cpu_flags()]
    return f"{cpu_name()} [{' '.join(flags) or 'no AVX-512/AMX flags'}]"


PURPOSES = ("training", "inference")


def resolve_precision(precision: str, gpu: bool = None, purpose: str = "training") -> str:
    """``auto`` -> the fastest policy measured to give the same results here (module table)."""
    if purpose not in PURPOSES:
        raise ValueError(f"purpose must be one of {PURPOSES}, got {purpose!r}")
    if precision != "auto":
        return precision
    if purpose == "training":
        return "float32"
    gpu = has_gpu() if gpu is None else gpu
    if gpu:
        return "float32"
    return "mixed_bfloat16" if has_amx() else "float32"


XLA_MIN_STEPS = 1000  # below this, XLA's extra compile time is not won back


def resolve_jit(jit_compile, precision: str, gpu: bool = None, steps: int = XLA_MIN_STEPS) -> bool:
    """``auto`` -> XLA only where it measured faster for training: nowhere at present (table
    above); ``steps`` is kept for the rule's compile-time threshold (XLA_MIN_STEPS)."""
    if isinstance(jit_compile, bool):
        return jit_compile
    text = str(jit_compile).strip().lower()
    if text in ("1", "true", "yes", "on"):
        return True
    if text in ("0", "false", "no", "off"):
        return False
    # Measured slower (AMX CPU, training step) or not measured (elsewhere): off.  Where a
    # future measurement favours XLA, the rule goes here, by machine, precision and steps.
    return False


def resolve(precision: str, jit_compile, steps: int = XLA_MIN_STEPS,
            purpose: str = "training") -> Tuple[str, bool]:
    """(precision, jit_compile) with every ``auto`` replaced by this machine's choice."""
    p = resolve_precision(precision, purpose=purpose)
    return p, resolve_jit(jit_compile, p, steps=steps)
