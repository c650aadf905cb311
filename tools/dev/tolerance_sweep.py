"""Run every test that compares two code paths over several draws; record the worst, the bound, the bug.

    python -m tools.dev.tolerance_sweep --draws 6 --json docs/runs/tolerance_sweep.json

The tests check each difference with the ``gap`` fixture and take their seeds or scene from
``draw`` (tests/conftest.py).  This runs them over draws 0..N-1, then the tests that can plant
the bug they exist for with it planted, and prints per test and quantity the worst draw (the
smallest margin, bound / measured), the bound and the bug's difference
(``tools.lab.tolerances``).  Not part of CI; not timings (shared cores are fine).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile

from flow2stereo_tf.demo.records import write_record
from tools.lab.tolerances import rows_text, summarise

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))  # tools/dev/ -> the root


def sweep(draws: int, plant: bool, select: str, work: str, jobs: int) -> list:
    """The gap records of ``pytest --draws N`` (or ``--plant``) over tests/ (``-k select``), the
    test files split over ``jobs`` processes."""
    base = [sys.executable, "-m", "pytest", "-q", "-m", "", "-p", "no:cacheprovider", "--draws", str(draws)] \
        + (["--plant"] if plant else []) + (["-k", select] if select else [])
    listed = subprocess.run(base + ["tests", "--collect-only"], cwd=ROOT, capture_output=True, text=True,
                            env={**os.environ, "PYTHONPATH": ROOT}).stdout.splitlines()
    files = sorted({line.split("::")[0] for line in listed if "::" in line})
    paths = [os.path.join(work, f"{'plant' if plant else 'draws'}_{i}.json") for i in range(min(jobs, len(files)))]
    procs = [subprocess.Popen(base + files[i::len(paths)] + ["--gap-record", path], cwd=ROOT,
                              env={**os.environ, "PYTHONPATH": ROOT}) for i, path in enumerate(paths)]
    for proc in procs:
        if proc.wait() not in (0, 1):  # 1: some draw exceeded its bound - recorded, shown below
            sys.exit(f"tolerance_sweep: pytest exited {proc.returncode}")
    gaps = []
    for path in paths:
        with open(path, encoding="utf-8") as f:
            gaps += json.load(f)
    return sorted(gaps, key=lambda g: (g["test"], g["quantity"], g["draw"]))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--draws", type=int, default=6, help="draws per test (seeds / scenes)")
    parser.add_argument("--plant-draws", type=int, default=2, help="draws per test with its bug planted")
    parser.add_argument("-k", dest="select", default="", help="pytest -k expression: a subset of the tests")
    parser.add_argument("--jobs", type=int, default=1, help="pytest processes (the test files split)")
    parser.add_argument("--json", default="", help="write the record here (docs/runs/tolerance_sweep.json)")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as work:
        gaps = sweep(args.draws, False, args.select, work, args.jobs)
        planted = sweep(args.plant_draws, True, args.select, work, args.jobs) if args.plant_draws else []
    rows = summarise(gaps, planted)
    print(rows_text(rows))
    record = {"draws": args.draws, "plant_draws": args.plant_draws, "rows": rows, "gaps": gaps,
              "planted": planted}
    write_record(args.json, record, argv)
    over = [r for r in rows if r["margin"] is not None and r["margin"] < 1]
    return 1 if over else 0


if __name__ == "__main__":
    raise SystemExit(main())
