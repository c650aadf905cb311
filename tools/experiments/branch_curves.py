"""Does a branch's gain grow with steps?  Evaluate every saved checkpoint of finished runs.

    python -m tools.experiments.branch_curves RUN [RUN ...] [--out runs/constraints/curves.json]

Each RUN is a training-run folder (``tools/experiments/constraint_branches.py`` or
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
import os

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")

from flow2stereo_tf.config import CONFIG_FILENAME, Config  # noqa: E402
from flow2stereo_tf.data.datasets import eval_samples  # noqa: E402
from flow2stereo_tf.demo.logger import logger  # noqa: E402
from flow2stereo_tf.demo.records import write_record  # noqa: E402
from flow2stereo_tf.demo.runs import evaluate as evaluate_model  # noqa: E402
from tools.lab.curves import run_curve  # noqa: E402

log = logger("curves")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+")
    p.add_argument("--out", default="", help="also write all curves here")
    args = p.parse_args(argv)

    samples_of = functools.lru_cache(maxsize=None)(lambda root: eval_samples(root, "synthetic"))

    def evaluate(run, prefix):
        cfg = Config.from_ini(os.path.join(run, CONFIG_FILENAME))
        return evaluate_model(prefix, samples_of(cfg.data.root), cfg.eval, os.path.basename(run))

    record = {"runs": [{"run": os.path.basename(os.path.normpath(r)),
                        "points": run_curve(os.path.abspath(r), evaluate, log)} for r in args.runs]}
    if args.out:
        write_record(args.out, record, argv)
    for r in record["runs"]:
        for pt in r["points"]:
            log(f"{r['run']} step {pt['step']}: flow EPE-noc {pt['flow']['EPE-noc']:.3f} "
                f"EPE-occ {pt['flow']['EPE-occ']:.3f}  stereo EPE-noc {pt['stereo']['EPE-noc']:.3f} "
                f"D1-all {pt['stereo']['D1-all']:.2f}")


if __name__ == "__main__":
    main()
