#!/usr/bin/env python
"""Combine several evaluation results into one paper-style table.

Each input is ``[NAME=]PATH`` where PATH is

* a result JSON written by ``flow2stereo eval`` (``eval_<dataset>.json`` / ``--json``),
* a JSON holding several named results, e.g. ``flow2stereo demo``'s
  ``summary.json`` ({"teacher": ..., "student": ..., "zero_flow": ..., "opencv": ...})
  - one row per result, NAME becomes a prefix,
* a checkpoint or run folder that holds ``eval_<dataset>.json`` (needs --dataset), or,
  with ``--root``, any checkpoint, which is then evaluated first.

Example (the ablation rows of Table 3)::

    python -m tools.make_tables --dataset kitti2015 \\
        "Lp=runs/lp" "Lp+Lq+Lt=runs/lp_lq_lt" "final=runs/student" --out tables/ablation
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from typing import List, Tuple

from flow2stereo_tf.config import Config
from flow2stereo_tf.data.datasets import eval_samples
from flow2stereo_tf.demo.runs import evaluate
from flow2stereo_tf.errors import DataError, Flow2StereoError
from flow2stereo_tf.evaluation.tables import format_table, write_all


def _is_result(obj) -> bool:
    return isinstance(obj, dict) and "flow" in obj and "stereo" in obj


def rows_from_json(path: str, name: str = "") -> List[Tuple[str, dict]]:
    """One result JSON -> [(name, result)]; a dict of named results -> one row each."""
    try:
        with open(path, encoding="utf-8") as f:
            obj = json.load(f)
    except (OSError, ValueError) as e:
        raise DataError(f"cannot read {path}: {e}") from None
    if _is_result(obj):
        return [(name or os.path.splitext(os.path.basename(path))[0], obj)]
    if isinstance(obj, dict):
        rows = [((f"{name} {k}" if name else k), v) for k, v in obj.items() if _is_result(v)]
        if rows:
            return rows
    raise DataError(f"{path} holds no evaluation result (needs 'flow' and 'stereo' keys)")


def rows_for_input(spec: str, dataset: str = "", root: str = "", config: str = "",
                   progress: bool = True) -> List[Tuple[str, dict]]:
    name, _, path = spec.rpartition("=") if "=" in spec else ("", "", spec)
    if os.path.isfile(path) and path.endswith(".json"):
        return rows_from_json(path, name)
    label = name or os.path.basename(os.path.normpath(path))
    if root:
        if not dataset:
            raise DataError("--root needs --dataset")
        return [(label, _evaluate(path, dataset, root, config, progress))]
    if os.path.isdir(path) and dataset:
        stored = os.path.join(path, f"eval_{dataset}.json")
        if os.path.isfile(stored):
            return rows_from_json(stored, label)
        raise DataError(f"{path} has no eval_{dataset}.json: run flow2stereo eval or pass --root")
    raise DataError(f"{spec}: not a result JSON (and no --dataset to look inside a folder)")


def _evaluate(checkpoint: str, dataset: str, root: str, config: str, progress: bool) -> dict:
    cfg = (Config.from_ini(config) if config else Config()).eval
    return evaluate(checkpoint, eval_samples(root, dataset), cfg, checkpoint, dataset=dataset,
                    progress=progress)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description="combine evaluation results into one table")
    p.add_argument("inputs", nargs="+", help="[NAME=]PATH of result JSONs or checkpoints")
    p.add_argument("--dataset", default="", help="kitti2012 / kitti2015 / synthetic")
    p.add_argument("--root", default="", help="dataset root: evaluate checkpoints first")
    p.add_argument("--config", default="", help="INI file with an [eval] section")
    p.add_argument("--title", default="")
    p.add_argument("--out", default="", help="write OUT.{json,csv,md,tex,txt}")
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)
    try:
        rows = []
        for spec in args.inputs:
            rows += rows_for_input(spec, args.dataset, args.root, args.config,
                                   not args.no_progress)
        print(format_table(rows, args.title))
        if args.out:
            out_dir, stem = os.path.split(os.path.abspath(args.out))
            paths = write_all(out_dir, stem, rows, args.title)
            print("wrote " + ", ".join(sorted(paths.values())))
    except Flow2StereoError as e:
        print(f"make_tables: error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
