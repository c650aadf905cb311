"""Write every marked table of README.md and docs/*.md from its record in docs/runs.

    python -m tools.dev.fill_experiment_tables           # rewrite the blocks
    python -m tools.dev.fill_experiment_tables --check   # exit 1, naming each block that differs

A block is the text between ``<!-- name -->`` and ``<!-- end name -->``; BLOCKS below says
which record writes which block (the machinery: ``tools.lab.doc_tables``).
"""
from __future__ import annotations

import argparse
import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))  # tools/dev/ -> the root

from tools.experiments.targets_size import size_table  # noqa: E402
from tools.lab import doc_tables as dt  # noqa: E402
from tools.lab.result_tables import (  # noqa: E402
    occlusion_split_table,
    out_of_frame_bins_table,
    stage1_table,
    stage2_control_table,
    stage2_table,
)

# Marked prose: the hand-written readings under two experiment tables of docs/reproduction.md.
# No record writes them; they are marked so that a new record's table is re-read with them.
PROSE_BLOCKS = ("stage1-constraints-reading", "stage2-reading", "stage2-warm-reading",
                "stage2-kitti-reading")

MEASURED_ON = ("demo_summary.json", "demo_summary_amx_xeon.json", "bench_idle_stage1_grey_fused_1.json",
               "bench_idle_stage1_grey_fused_2.json", "demo_summary_zen5.json",
               "bench_amd_epyc_zen5_avx512bf16.json", "bench_pairs_zen5.json",
               "bench_amd_epyc_avx2.json")


def _stage1_merged(records):
    """One stage-1 table of several branch records from the same warm teacher."""
    merged = dict(records[0])
    merged["branches"] = [b for r in records for b in r["branches"]]
    return stage1_table(merged)


# The README's rows of the stage-2 record: the teacher, its v3 student and the oracle v3.
SUMMARY_ROWS = ("| stage 2 |", "|---|", "| teacher L_p |", "|   v3 (", "|   oracle v3 (")


def _summary(record) -> str:
    """The few rows of ``stage2_table`` that the README shows (SUMMARY_ROWS, in that order)."""
    lines = stage2_table(record).splitlines()
    return "\n".join(ln for start in SUMMARY_ROWS for ln in lines if ln.startswith(start))


# The README's rows of the KITTI-geometry record: the teacher, the control and the v2 / v3 / oracle v3
# students of 300 steps, the v3 and oracle v3 students of 4800, changes against the control.
KITTI_SUMMARY_ROWS = ("| stage 2 (change", "|---|", "| teacher L_p |", "|   control:",
                      "|   v2 (300 ", "|   v3 (300 ", "|   v3 (4800 ", "|   oracle v3 (300 ",
                      "|   oracle v3 (4800 ")


def _kitti_summary(record) -> str:
    lines = stage2_control_table(record).splitlines()
    teachers = [k for k, ln in enumerate(lines) if ln.startswith("| teacher ")]
    if len(teachers) > 1:  # the first teacher's rows only: later teachers are in docs/reproduction.md
        lines = lines[:teachers[1]]
    return "\n".join(ln for start in KITTI_SUMMARY_ROWS for ln in lines if ln.startswith(start))


def _one(make):
    return lambda records: make(records[0])


BLOCKS = (
    dt.Block("README.md", "demo-time-zen5", ("demo_summary_zen5.json",), dt.demo_time),
    dt.Block("README.md", "demo-table", ("demo_summary.json",), dt.demo_table),
    dt.Block("README.md", "results-kitti-summary", ("stage2_kitti_geometry.json",),
             _one(_kitti_summary)),
    dt.Block("README.md", "results-summary", ("stage2_warm_teacher.json",), _one(_summary)),
    dt.Block("docs/reproduction.md", "results-stage1", ("stage1_constraints.json",
                                                       "stage1_constraints_2000.json"), _stage1_merged),
    dt.Block("docs/reproduction.md", "stage1-constraints-table", ("stage1_constraints.json",),
             _one(stage1_table)),
    dt.Block("docs/reproduction.md", "stage1-constraints-2000-table", ("stage1_constraints_2000.json",),
             _one(stage1_table)),
    dt.Block("docs/reproduction.md", "stage2-table", ("stage2_variants.json",), _one(stage2_table)),
    dt.Block("docs/reproduction.md", "stage2-kitti-table", ("stage2_kitti_geometry.json",),
             _one(stage2_control_table)),
    dt.Block("docs/reproduction.md", "stage2-kitti-bins", ("stage2_kitti_geometry.json",),
             _one(out_of_frame_bins_table)),
    dt.Block("docs/reproduction.md", "stage2-warm-table", ("stage2_warm_teacher.json",),
             _one(stage2_table)),
    dt.Block("docs/reproduction.md", "stage2-warm-split", ("stage2_warm_teacher.json",),
             _one(occlusion_split_table)),
    dt.Block("docs/stage2.md", "targets-size", ("targets_size.json",), size_table),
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
    dt.Block("docs/reproduction.md", "warm-teacher-table", ("warm_teacher.json",), dt.warm_teacher_table),
    dt.Block("docs/reproduction.md", "occlusion-breakdown-table", ("stage2_occlusion_breakdown.json",),
             dt.occlusion_breakdown_table),
    dt.Block("docs/notebook.md", "bf16-training-table", ("bf16_training_ab.json", "warm_teacher.json"),
             dt.bf16_training_table),
    dt.Block("docs/notebook.md", "constraints-probe-table", ("stage1_constraints_probe.json",),
             _one(stage1_table)),
    dt.Block("docs/notebook.md", "later-start-table", ("stage1_later_start.json",), _one(stage1_table)),
    dt.Block("docs/notebook.md", "branch-curves-table", ("stage1_branch_curves.json", "warm_teacher.json"),
             dt.branch_curves_table(("L_p_sum_seed0", "L_p_L_q_L_t_sum_seed0", "L_p_L_t_sum_seed0",
                                     "L_p_sum_seed1", "L_p_L_q_L_t_sum_seed1"))),
    dt.Block("docs/notebook.md", "error-consistency-table", ("stage1_error_consistency.json",),
             dt.error_consistency_table),
    dt.Block("docs/notebook.md", "constraint-pull-table", ("diagnose_warm_teacher.json",),
             dt.constraint_pull_table),
    dt.Block("docs/synthetic.md", "synthetic-histograms", ("synthetic_worlds.json",), dt.synthetic_histograms),
    dt.Block("docs/synthetic.md", "synthetic-default-world", ("synthetic_worlds.json",),
             dt.synthetic_world_summary),
    dt.Block("docs/synthetic.md", "synthetic-presets", ("synthetic_worlds.json",), dt.synthetic_presets_table),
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
