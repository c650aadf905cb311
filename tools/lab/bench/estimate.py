"""How long a ``tools/bench.py`` run takes on the 2-core AVX2 AMD EPYC, before it starts.

The model counts what each selected row runs (warm-up and timed calls, the lone convs of the
interleaved ceiling, traces, peak-memory subprocesses) and prices the calls with the per-row
times of that machine's idle record (:data:`REFERENCE`, docs/runs).  The fixed costs that a
record has no row for (tracing and first call of a step or a forward, XLA's compile, a
subprocess's start) are in the ratios measured as process CPU time of tiny runs, scaled so
that the recorded command's estimate is the recorded run's duration (``duration_s``, 1517 s).
A size without a row is priced from the nearest recorded size by FLOPs; a group without rows
(bf16, stage 2, tf.data, OpenCV on this machine) is named, not priced.
"""
from __future__ import annotations

import json
import os
from typing import Dict, Optional

from tools.lab.bench.flops import CEILING_CONVS, CEILING_ROW_CONV, pwc_flops
from tools.lab.bench.forward import forward_plan
from tools.lab.bench.rows import sid
from tools.lab.bench.stage1 import (
    PEAK_VARIANTS,
    peak_sizes,
    stage1_plan,
    stage1_rounds,
    stage1_sizes,
)

REFERENCE = "bench_amd_epyc_avx2_idle.json"
RUNS = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(os.path.dirname(
    os.path.abspath(__file__))))), "docs", "runs")

# Fixed costs in seconds on the reference machine (see the module docstring): trace + first
# call of a 12-pair stage-1 step and of a forward, XLA's compile of the forward, the start of a
# peak-memory subprocess (Python, TensorFlow, the model) and of the bench itself.
# Ratios 5 : 1 : 2 : 2 : 2 (a 12-pair step took 29 s of CPU for its trace and first call at
# 32x64, where its run takes 0.6 s), fitted to the 1517 s run of the recorded command.
FIXED_S = {"step_trace": 32.4, "forward_trace": 6.5, "xla_compile": 13.0, "child_start": 13.0,
           "start": 13.0}


def reference_rows(path: Optional[str] = None) -> Dict[str, dict]:
    with open(path or os.path.join(RUNS, REFERENCE), encoding="utf-8") as f:
        return {r["id"]: r for r in json.load(f)["rows"]}


def _conv_s(shape, gflops: float) -> float:
    n, h, w, cin, cout, _ = shape
    return 2 * 9 * cin * cout * n * h * w / (gflops * 1e9)


RECORDED_SIZES = ((64, 192), (128, 384), (320, 896), (384, 1280))
TIME_ROWS = {"shared": "stage1_step_fp32", "separate": "stage1_separate_fp32",
             "lowmem": "stage1_lowmem_fp32"}
RATIO_ROWS = {"s2b": "stage1_dilation_speedup", "census": "stage1_census_speedup"}


def _nearest(rows, prefix: str, size, field: str):
    """(recorded size, value) of row ``prefix_S`` at the recorded size nearest ``size``."""
    known = [s for s in RECORDED_SIZES if rows.get(f"{prefix}_{sid(s)}", {}).get(field)]
    if not known:
        return None, None
    near = min(known, key=lambda s: abs(s[0] * s[1] - size[0] * size[1]))
    return near, rows[f"{prefix}_{sid(near)}"][field]


def _scaled(rows, prefix: str, size) -> Optional[float]:
    """Seconds of row ``prefix_S`` at ``size``: the nearest recorded size's, scaled by FLOPs."""
    near, ms = _nearest(rows, prefix, size, "ms")
    return None if near is None else ms / 1e3 * pwc_flops(*size) / pwc_flops(*near)


def _step_s(rows, variant: str, size) -> Optional[float]:
    if variant in TIME_ROWS:
        return _scaled(rows, TIME_ROWS[variant], size)
    shared = _scaled(rows, TIME_ROWS["shared"], size)
    ratio = _nearest(rows, RATIO_ROWS[variant], size, "value")[1] if variant in RATIO_ROWS else None
    return shared * ratio if shared and ratio else None  # bf16: no reference row


# Of a warm-up second of the bench, the part a peak-memory subprocess beside it gets: the
# traces run on one core each, the steps' first runs share both (conservative: a half).
OVERLAP = 0.5


def estimate_s(args, want, on_cpu: bool = True, rows: Optional[Dict[str, dict]] = None,
               sequential_children: bool = False) -> dict:
    """{"total": seconds, "groups": {group: seconds}, "unpriced": [what has no reference]}.

    ``sequential_children``: price the peak subprocesses as the recorded run made them, one
    after another once a size was timed, after one in-process try of the first step (the
    model's calibration, ``tests/test_bench_json.py``)."""
    rows = rows or reference_rows()
    gflops = rows["conv_ceiling_fp32"]["gflops"]
    ceiling_s = sum(_conv_s(shape, gflops) for shape in CEILING_CONVS.values())
    groups, unpriced = {"start": FIXED_S["start"]}, []
    lone = [k for k in ("lone_conv_fp32", "lone_matmul_fp32") if want(k)]
    if "ceilings" not in args.skip_set and lone:
        groups["ceilings"] = (2 + args.repeats) * (_conv_s(CEILING_ROW_CONV, rows["lone_conv_fp32"]["gflops"])
                                                   + 2 * 2048 ** 3 / (rows["lone_matmul_fp32"]["gflops"] * 1e9))
    needed = forward_plan(args, want) if "forward" not in args.skip_set else {}
    if needed:
        calls = 2 + args.repeats
        total = 2 * ceiling_s + 2 * args.repeats * ceiling_s  # warm-up, then re-warmed + timed
        for v, size in needed:
            s = _scaled(rows, f"forward_{v}", size)
            if s is None:
                unpriced.append(f"forward_{v}_{sid(size)}")
                continue
            total += calls * s + FIXED_S["forward_trace"] + (FIXED_S["xla_compile"] if v == "xla" else 0)
        groups["forward"] = total
    if "stage1" not in args.skip_set:
        credit, probe = 0.0, sequential_children
        measured = set(peak_sizes(args))
        for size in stage1_sizes(args):
            plan = stage1_plan(want, size)
            if not any(plan.values()):
                continue
            rounds = stage1_rounds(args, size)
            warm, timed, children = ceiling_s, 2 * rounds * ceiling_s, 0.0
            for variant in (k for k, on in plan.items() if on):
                s = _step_s(rows, variant, size)
                if s is None:
                    unpriced.append(f"stage1 {variant} {sid(size)}")
                    continue
                warm += FIXED_S["step_trace"] + s
                timed += rounds * s
                if on_cpu and variant in PEAK_VARIANTS and tuple(size) in measured:
                    children += FIXED_S["child_start"] + FIXED_S["step_trace"] + s
                    if probe:  # the old in-process try: one more run of the first step
                        children, probe = children + s, False
            if sequential_children:
                wait = children
            else:  # children run beside the warm-up calls (memory.PeakChildren)
                free = OVERLAP * warm + credit
                wait, credit = max(0.0, children - free), max(0.0, free - children)
            groups[f"stage1 {sid(size)}"] = warm + timed + wait
    for group in ("bf16_epe", "stage2", "data", "opencv", "users"):
        if group not in args.skip_set and any(want(i) for i in _group_ids(args, group)):
            unpriced.append(group)
    return {"total": sum(groups.values()), "groups": groups, "unpriced": unpriced}


def _group_ids(args, group: str):
    from tools.lab.bench.data import data_ids
    from tools.lab.bench.stage2 import stage2_ids
    from tools.lab.bench.users import users_ids
    return {"users": lambda: users_ids(args),
            "bf16_epe": lambda: ["bf16_flow_change", "bf16_epe_change"],
            "stage2": lambda: stage2_ids(args), "data": lambda: data_ids(args),
            "opencv": lambda: [f"opencv_{k}_{sid(args.size[0])}" for k in ("dis", "sgbm")]}[group]()


def describe(estimate: dict) -> str:
    parts = ", ".join(f"{g} {s:.0f} s" for g, s in estimate["groups"].items())
    left = f"; not priced: {', '.join(estimate['unpriced'])}" if estimate["unpriced"] else ""
    return (f"estimated {estimate['total'] / 60:.1f} min on the 2-core AVX2 EPYC of "
            f"docs/runs/{REFERENCE} ({parts}){left}")
