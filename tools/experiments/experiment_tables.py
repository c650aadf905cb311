"""Print the Markdown tables of recorded experiments (``tools.lab.result_tables``).

    python -m tools.experiments.experiment_tables docs/runs/stage1_constraints.json docs/runs/stage2_variants.json
"""
from __future__ import annotations

import argparse
import json

from tools.lab.result_tables import (  # noqa: E402
    occlusion_split_table,
    stage1_table,
    stage2_table,
)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description="Print the Markdown tables of recorded experiments.")
    p.add_argument("records", nargs="+", metavar="RECORD", help="docs/runs/*.json of stage 1 or stage 2")
    for path in p.parse_args(argv).records:
        with open(path, encoding="utf-8") as f:
            record = json.load(f)
        if "branches" in record:
            print(f"{path}:\n\n{stage1_table(record)}\n")
        else:
            print(f"{path}:\n\n{stage2_table(record)}\n\n{occlusion_split_table(record)}\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
