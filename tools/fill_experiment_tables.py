"""Write every marked table of README.md and docs/*.md from its record in docs/runs.

    python tools/fill_experiment_tables.py           # rewrite the blocks
    python tools/fill_experiment_tables.py --check   # exit 1, naming each block that differs

A block is the text between ``<!-- name -->`` and ``<!-- end name -->``; BLOCKS below says
which record writes which block (the machinery: ``flow2stereo_tf.experiments.doc_tables``).
"""
from __future__ import annotations

import argparse
import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, "tools"))

from flow2stereo_tf.experiments import doc_tables as dt  # noqa: E402
from flow2stereo_tf.experiments.result_tables import (  # noqa: E402
    occlusion_split_table,
    stage1_table,
    stage2_table,
)
from flow2stereo_tf.experiments.tolerances import tolerance_table  # noqa: E402

# Marked prose: the hand-written readings under two experiment tables of docs/reproduction.md.
# No record writes them; they are marked so that a new record's table is re-read with them.
PROSE_BLOCKS = ("stage1-constraints-reading", "stage2-reading", "stage2-warm-reading")

MEASURED_ON = ("demo_summary.json", "bench_idle_stage1_grey_fused_1.json",
               "bench_idle_stage1_grey_fused_2.json", "bench_amd_epyc_avx2.json")


def _stage1_merged(records):
    """One stage-1 table of several branch records from the same warm teacher."""
    merged = dict(records[0])
    merged["branches"] = [b for r in records for b in r["branches"]]
    return stage1_table(merged)


def _one(make):
    return lambda records: make(records[0])


BLOCKS = (
    dt.Block("README.md", "demo-time", ("demo_summary.json",), dt.demo_time),
    dt.Block("README.md", "demo-table", ("demo_summary.json",), dt.demo_table),
    dt.Block("README.md", "measured-on", MEASURED_ON, dt.measured_on_table(MEASURED_ON, "docs/runs/")),
    dt.Block("README.md", "results-stage1", ("stage1_constraints.json", "stage1_constraints_2000.json"),
             _stage1_merged),
    dt.Block("README.md", "results-stage2", ("stage2_warm_teacher.json",), _one(stage2_table)),
    dt.Block("README.md", "results-stage2-split", ("stage2_warm_teacher.json",),
             _one(occlusion_split_table)),
    dt.Block("docs/reproduction.md", "stage1-constraints-table", ("stage1_constraints.json",),
             _one(stage1_table)),
    dt.Block("docs/reproduction.md", "stage1-constraints-2000-table", ("stage1_constraints_2000.json",),
             _one(stage1_table)),
    dt.Block("docs/reproduction.md", "stage2-table", ("stage2_variants.json",), _one(stage2_table)),
    dt.Block("docs/reproduction.md", "stage2-warm-table", ("stage2_warm_teacher.json",),
             _one(stage2_table)),
    dt.Block("docs/reproduction.md", "stage2-warm-split", ("stage2_warm_teacher.json",),
             _one(occlusion_split_table)),
    dt.Block("docs/performance.md", "measured-on", MEASURED_ON, dt.measured_on_table(MEASURED_ON, "runs/")),
    dt.Block("docs/performance.md", "bench-amd-epyc", ("bench_amd_epyc_avx2.json",), dt.bench_table),
    dt.Block("docs/performance.md", "step-idle", ("bench_idle_stage1.json",), dt.stage1_step_table),
    dt.Block("docs/performance.md", "step-idle-bf16", ("bench_idle_stage1_bf16.json",), dt.stage1_step_table),
    dt.Block("docs/performance.md", "step-census", ("bench_idle_stage1_census.json",), dt.stage1_step_table),
    dt.Block("docs/performance.md", "bench-grey-fused-1", ("bench_idle_stage1_grey_fused_1.json",),
             dt.stage1_step_table),
    dt.Block("docs/performance.md", "bench-grey-fused-2", ("bench_idle_stage1_grey_fused_2.json",),
             dt.stage1_step_table),
    dt.Block("docs/performance.md", "bench-peak-320x896", ("bench_peak_stage1_320x896.json",),
             dt.bench_table),
    dt.Block("docs/performance.md", "step-breakdown", ("step_breakdown_stage1.json",), dt.bench_table),
    dt.Block("docs/tests.md", "tolerance-sweep", ("tolerance_sweep.json",), tolerance_table),
)


def main(argv=None) -> int:
    try:
        return _run(argv)
    except dt.DataError as e:  # a missing block or record: one line, status 2
        print(f"fill_experiment_tables: {e}", file=sys.stderr)
        return 2


def _run(argv) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true",
                        help="write nothing; exit 1 if a block differs from its record")
    args = parser.parse_args(argv)
    problems = dt.unregistered_markers(ROOT, BLOCKS, PROSE_BLOCKS)
    if args.check:
        problems += dt.stale_blocks(ROOT, BLOCKS)
        for line in problems:
            print(line)
        return 1 if problems else 0
    for line in problems:
        print(line)
    for doc in dt.fill(ROOT, BLOCKS):
        print(f"rewrote {doc}")
    return 1 if problems else 0


if __name__ == "__main__":
    raise SystemExit(main())
