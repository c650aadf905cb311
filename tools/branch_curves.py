"""Does a branch's gain grow with steps?  Evaluate every saved checkpoint of finished runs.

    python tools/branch_curves.py RUN [RUN ...] [--out runs/constraints/curves.json]

Each RUN is a training-run folder (``tools/constraint_branches.py`` or
``tools/stage2_variants.py`` output) whose ``checkpoints/`` keeps its intermediate
checkpoints (the branches save every quarter of their steps).  Every checkpoint is
evaluated once on the world's KITTI-style pairs (``train.data.root`` of the run's
config); results are cached in ``RUN/curve.json``, so a re-run only evaluates what is new.
The record ``--out`` is ``{"runs": [{"run": name, "points": [{"step", "flow", "stereo"}]}]}``
with the metric keys of ``flow2stereo eval --json``.
"""
from __future__ import annotations

import argparse
import functools
import json
import os
import re
import sys

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")


def log(msg):
    print(f"[curves] {msg}", file=sys.stderr, flush=True)


def checkpoint_steps(run: str):
    """The steps of the checkpoints in ``run/checkpoints`` (from the ``ckpt-N.index`` names)."""
    folder = os.path.join(run, "checkpoints")
    names = os.listdir(folder) if os.path.isdir(folder) else []
    return sorted(int(m.group(1)) for m in (re.fullmatch(r"ckpt-(\d+)\.index", n) for n in names)
                  if m)


def run_curve(run: str, evaluate) -> list:
    """``[{"step", "flow", "stereo"}]`` for every checkpoint of ``run``, cached in curve.json."""
    cache_path = os.path.join(run, "curve.json")
    points = {}
    if os.path.isfile(cache_path):
        with open(cache_path, encoding="utf-8") as f:
            points = {p["step"]: p for p in json.load(f)}
    for step in checkpoint_steps(run):
        if step in points:
            continue
        log(f"{os.path.basename(run)}: step {step}")
        metrics = evaluate(run, os.path.join(run, "checkpoints", f"ckpt-{step}"))
        points[step] = {"step": step, "flow": metrics["flow"], "stereo": metrics["stereo"]}
        tmp = cache_path + ".tmp"
        with open(tmp, "w", encoding="utf-8") as f:
            json.dump([points[s] for s in sorted(points)], f, indent=1, allow_nan=False)
        os.replace(tmp, cache_path)
    return [points[s] for s in sorted(points)]


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+")
    p.add_argument("--out", default="", help="also write all curves here")
    args = p.parse_args(argv)

    from flow2stereo_tf.config import Config
    from flow2stereo_tf.data.datasets import eval_samples
    from flow2stereo_tf.evaluation.loop import evaluate_model
    from flow2stereo_tf.networks.model_io import load_model

    samples_of = functools.lru_cache(maxsize=None)(lambda root: eval_samples(root, "synthetic"))

    def evaluate(run, prefix):
        cfg = Config.from_ini(os.path.join(run, "config.ini"))
        return evaluate_model(load_model(prefix), samples_of(cfg.data.root), cfg.eval,
                              dataset="synthetic", predictor=os.path.basename(run), progress=False)

    record = {"runs": [{"run": os.path.basename(os.path.normpath(r)),
                        "points": run_curve(os.path.abspath(r), evaluate)} for r in args.runs]}
    if args.out:
        with open(args.out, "w", encoding="utf-8") as f:
            json.dump(record, f, indent=1, allow_nan=False)
    for r in record["runs"]:
        for pt in r["points"]:
            log(f"{r['run']} step {pt['step']}: flow EPE-noc {pt['flow']['EPE-noc']:.3f} "
                f"EPE-occ {pt['flow']['EPE-occ']:.3f}  stereo EPE-noc {pt['stereo']['EPE-noc']:.3f} "
                f"D1-all {pt['stereo']['D1-all']:.2f}")


if __name__ == "__main__":
    main()
