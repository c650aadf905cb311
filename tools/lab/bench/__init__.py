"""The benchmarks of ``tools/bench.py`` and ``tools/experiments/step_breakdown.py``: timing, FLOP counts,
the stage-1 / stage-2 steps they time, peak memory, and the groups of rows.

Every row is ``rows.row(...)`` (``{id, label, ms, gflops, ceiling_ratio, peak_mb, value, unit,
note}``); the group functions take the tools' parsed options (``argparse.Namespace``) and a
``want(row_id)`` selection.  Speed is never asserted in tests.
"""
