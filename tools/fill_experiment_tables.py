"""Refresh the experiment tables of docs/reproduction.md from the records (between the markers).

    python tools/fill_experiment_tables.py

Replaces the text between ``<!-- stage1-constraints-table -->`` and its end marker with
``tools/experiment_tables.py``'s table of docs/runs/stage1_constraints.json, and likewise for
``<!-- stage1-constraints-2000-table -->`` and docs/runs/stage1_constraints_2000.json (the
2000-step branches), and ``<!-- stage2-table -->`` and docs/runs/stage2_variants.json.
"""
from __future__ import annotations

import json
import os
import re
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "tools"))

from experiment_tables import stage1_table, stage2_table  # noqa: E402


def fill(text: str, marker: str, table: str) -> str:
    pattern = re.compile(rf"(<!-- {marker} -->\n).*?(<!-- end {marker} -->)", re.S)
    if not pattern.search(text):
        raise SystemExit(f"docs/reproduction.md: no <!-- {marker} --> block")
    return pattern.sub(lambda m: m.group(1) + table + "\n" + m.group(2), text)


def main() -> int:
    doc = os.path.join(ROOT, "docs", "reproduction.md")
    with open(doc, encoding="utf-8") as f:
        text = f.read()
    for marker, record, make in (("stage1-constraints-table", "stage1_constraints.json", stage1_table),
                                 ("stage1-constraints-2000-table", "stage1_constraints_2000.json",
                                  stage1_table),
                                 ("stage2-table", "stage2_variants.json", stage2_table)):
        with open(os.path.join(ROOT, "docs", "runs", record), encoding="utf-8") as f:
            text = fill(text, marker, make(json.load(f)))
    with open(doc, "w", encoding="utf-8") as f:
        f.write(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
