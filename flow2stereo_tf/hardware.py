"""What this machine is, and the compute settings that are fastest on it (``auto`` in the config).

``[train] precision = auto`` and ``[train] jit_compile = auto`` (the defaults) resolve here, once
per run, from CPU features; the rule is a table of measurements, not a guess (docs/performance.md):

==========================  ============================  =====================================
machine                     precision                     jit_compile (XLA)
==========================  ============================  =====================================
CPU with AMX (amx_bf16)     mixed_bfloat16 (64x192 step   off (XLA slowed the bf16 step
                            1.24x, 384x1280 forward       679 vs 605 ms and the forward 0.88x,
                            2.7x faster than float32)     and traces 3-4x longer)
CPU without AMX             float32 (bf16 was 0.93x:      on for runs of >= 1000 steps (the
                            emulated, slower)             forward was 1.09x faster with XLA;
                                                          compiling costs ~20 s more, which
                                                          short runs and tests never win back)
GPU                         float32 (not yet measured     off (not yet measured here)
                            here; set mixed_float16 by
                            hand)
==========================  ============================  =====================================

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


def describe() -> str:
    """One line naming the CPU and the flags that decide the settings, for logs and benchmarks."""
    flags = [f for f in FLAGS_OF_INTEREST if f in cpu_flags()]
    return f"{cpu_name()} [{' '.join(flags) or 'no AVX-512/AMX flags'}]"


def resolve_precision(precision: str, gpu: bool = None) -> str:
    """``auto`` -> the fastest measured policy for this machine (see the module table)."""
    if precision != "auto":
        return precision
    gpu = has_gpu() if gpu is None else gpu
    if gpu:
        return "float32"
    return "mixed_bfloat16" if has_amx() else "float32"


XLA_MIN_STEPS = 1000  # below this, XLA's extra compile time is not won back


def resolve_jit(jit_compile, precision: str, gpu: bool = None, steps: int = XLA_MIN_STEPS) -> bool:
    """``auto`` -> XLA only where it measured faster: float32 on a CPU without AMX, long runs."""
    if isinstance(jit_compile, bool):
        return jit_compile
    text = str(jit_compile).strip().lower()
    if text in ("1", "true", "yes", "on"):
        return True
    if text in ("0", "false", "no", "off"):
        return False
    gpu = has_gpu() if gpu is None else gpu
    return (not gpu) and precision == "float32" and not has_amx() and steps >= XLA_MIN_STEPS


def resolve(precision: str, jit_compile, steps: int = XLA_MIN_STEPS) -> Tuple[str, bool]:
    """(precision, jit_compile) with every ``auto`` replaced by this machine's choice."""
    p = resolve_precision(precision)
    return p, resolve_jit(jit_compile, p, steps=steps)
