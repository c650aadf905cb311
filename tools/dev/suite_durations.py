"""Where CI's time goes: run ``CI=true bash .ci/run`` (or read a saved log of it) and record each step.

    python -m tools.dev.suite_durations --json /work/runs/suite_durations.json [--log CI.log]
    python -m tools.dev.suite_durations --parse CI.log --json OUT.json   # a log already made

Records the default run and the slow step (seconds, passed, skipped, failed, and the slowest
tests ``.ci/run`` lists) and the wheel check's seconds, with the provenance of the checkout as it
was when the run started (so write the record outside the work tree, or commit it after: a
record written into a tracked file would make the checkout dirty).  A heavy job: run it alone
on idle cores (``../shared/bin/heavy``), and name the CPU kind next to its figures.
"""
from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
from typing import Dict, List

from flow2stereo_tf.atomic import write_json
from flow2stereo_tf.demo.provenance import provenance

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))  # tools/dev/ -> the root
CI_COMMAND = "CI=true bash .ci/run"

# pytest's closing line: "=== 1008 passed, 40 skipped, 29 deselected, 2 warnings in 600.40s (0:10:00) ==="
_SUMMARY = re.compile(r"^=+ (?P<counts>.*?) in (?P<seconds>[0-9.]+)s(?: \([0-9:]+\))? =+$")
_COUNT = re.compile(r"(?P<n>\d+) (?P<what>passed|failed|skipped|deselected|errors?|xfailed|xpassed|warnings?)")
_SINGULAR = {"errors": "error", "warnings": "warning"}
# a --durations line: "29.58s call     tests/test_stage2.py::test_student_..."
_DURATION = re.compile(r"^(?P<seconds>[0-9.]+)s (?P<phase>setup|call|teardown) +(?P<test>\S+)$")
_WHEEL = re.compile(r"^wheel check: passed in (?P<seconds>\d+(?:\.\d+)?) s$")


def parse_log(text: str) -> Dict[str, object]:
    """The steps of a ``.ci/run`` log: ``{"default": step, "slow": step, "wheel_check_seconds"}``
    (a step: ``{"seconds", "passed", "failed", "skipped", "slowest": [{"seconds", "phase",
    "test"}]}``); a step or the wheel check the log does not reach is None.

    Raises ValueError for a log with no pytest summary line at all (not a CI log).
    """
    steps: List[Dict[str, object]] = []
    slowest: List[Dict[str, object]] = []
    wheel = None
    for line in text.splitlines():
        line = line.rstrip()
        m = _DURATION.match(line)
        if m:
            slowest.append({"seconds": float(m["seconds"]), "phase": m["phase"], "test": m["test"]})
            continue
        m = _SUMMARY.match(line)
        if m and _COUNT.search(m["counts"]):
            counts = {_SINGULAR.get(c["what"], c["what"]): int(c["n"]) for c in _COUNT.finditer(m["counts"])}
            steps.append({"seconds": float(m["seconds"]), "passed": counts.get("passed", 0),
                          "failed": counts.get("failed", 0) + counts.get("error", 0),
                          "skipped": counts.get("skipped", 0), "slowest": slowest})
            slowest = []
            continue
        m = _WHEEL.match(line)
        if m:
            wheel = float(m["seconds"])
    if not steps:
        raise ValueError("no pytest summary line (=== N passed ... in S s ===): not a log of .ci/run")
    return {"default": steps[0], "slow": steps[1] if len(steps) > 1 else None,
            "wheel_check_seconds": wheel}


def run_ci(log_path: str) -> str:
    """Run ``.ci/run`` with CI=true, its output shown and kept in ``log_path``; returns the log."""
    lines = []
    with open(log_path, "w", encoding="utf-8") as log:
        proc = subprocess.Popen(["bash", os.path.join(ROOT, ".ci", "run")], cwd=ROOT,
                                env={**os.environ, "CI": "true"},
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        for line in proc.stdout:
            sys.stdout.write(line)
            log.write(line)
            lines.append(line)
        proc.wait()
    return "".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--json", required=True, help="the record to write")
    p.add_argument("--log", default="", help="keep the CI log here (default: beside --json)")
    p.add_argument("--parse", default="", help="read this log instead of running CI")
    args = p.parse_args(argv)
    # the checkout as the run starts (a --parse: this process's; parse a log on the commit that made it)
    made = {**provenance(None if argv is None else [sys.argv[0], *argv]), "measured": CI_COMMAND}
    if args.parse:
        with open(args.parse, encoding="utf-8") as f:
            text = f.read()
        made["log"] = os.path.abspath(args.parse)
    else:
        made["log"] = os.path.abspath(args.log or os.path.splitext(args.json)[0] + ".log")
        text = run_ci(made["log"])
    record = {"what": f"{CI_COMMAND} on a clean copy of the checkout: the default suite (-m 'not slow'), "
                      "the slow step and the wheel check, with the slowest tests of each",
              **parse_log(text)}
    record["provenance"] = made
    write_json(args.json, record)
    d, s = record["default"], record["slow"]
    print(f"default {d['seconds']:.0f} s ({d['passed']} passed, {d['failed']} failed); "
          + (f"slow {s['seconds']:.0f} s ({s['passed']} passed, {s['failed']} failed); " if s else "no slow step; ")
          + (f"wheel {record['wheel_check_seconds']:.0f} s" if record["wheel_check_seconds"] else "no wheel check"))
    return 0 if d["failed"] == 0 and (s is None or s["failed"] == 0) and record["wheel_check_seconds"] else 1


if __name__ == "__main__":
    sys.exit(main())
