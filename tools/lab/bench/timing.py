"""Wall-clock timing of TF functions: medians, and interleaved rounds for fair ratios."""
from __future__ import annotations

import statistics
import time
from typing import Callable

import tensorflow as tf


def force(x):
    for t in tf.nest.flatten(x):
        if hasattr(t, "numpy"):
            t.numpy()


def median_ms(fn: Callable[[], object], repeats: int = 5, warmup: int = 2) -> float:
    """Median wall time of ``fn()`` in ms after ``warmup`` calls (results forced to host)."""
    for _ in range(warmup):
        force(fn())
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        force(fn())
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
                force(fn())
            live[name] = fn
        except Exception:  # e.g. XLA unsupported on this device
            pass
    times = {name: [] for name in live}
    for _ in range(repeats):
        for name, fn in live.items():
            if name in rewarm:
                force(fn())
            t0 = time.perf_counter()
            force(fn())
            times[name].append((time.perf_counter() - t0) * 1e3)
    return {name: statistics.median(times[name]) if name in times else float("nan") for name in fns}
