#!/usr/bin/env python
"""Print the paper-style table for the classical baselines on one dataset.

    python -m tools.baselines --dataset kitti2015 --root /data/kitti
    python -m tools.baselines --dataset motorcycle          # skimage's Middlebury pair

Rows: zero flow, and OpenCV DIS optical flow (preset medium) with StereoSGBM
(3-way) for the stereo columns, all scored by flow2stereo_tf.evaluation.metrics.
"""
from __future__ import annotations

import argparse
import sys

from flow2stereo_tf.config import Config
from flow2stereo_tf.data.datasets import dataset_names, eval_samples
from flow2stereo_tf.errors import Flow2StereoError
from flow2stereo_tf.evaluation.baselines import baseline_results
from flow2stereo_tf.evaluation.tables import format_table, write_all
from tools.lab.motorcycle import motorcycle_sample

ROW_NAMES = {"zero_flow": "Zero flow", "opencv": "OpenCV DIS-medium / SGBM"}


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--dataset", required=True,
                   choices=(*dataset_names(ground_truth=True), "motorcycle"))
    p.add_argument("--root", default=None, help="dataset root (not needed for motorcycle)")
    p.add_argument("--config", default=None, help="INI file with an [eval] section")
    p.add_argument("--aggregation", choices=("pooled", "per_image"), default=None)
    p.add_argument("--outlier-rule", choices=("paper", "absolute"), default=None)
    p.add_argument("--num-disparities", type=int, default=None,
                   help="SGBM disparity range (default 128; 64 for motorcycle)")
    p.add_argument("--limit", type=int, default=0, help="first N scenes only (0 = all)")
    p.add_argument("--out", default=None, help="folder for baselines_<dataset>.{json,csv,md,tex}")
    p.add_argument("--no-progress", action="store_true")
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        cfg = Config.from_ini(args.config) if args.config else Config()
        over = {"eval.aggregation": args.aggregation, "eval.outlier_rule": args.outlier_rule}
        cfg = cfg.override({k: v for k, v in over.items() if v is not None}).eval
        if args.dataset == "motorcycle":
            samples, nd = [motorcycle_sample()], args.num_disparities or 64
        else:
            if not args.root:
                raise Flow2StereoError(f"--root is required for --dataset {args.dataset}")
            samples, nd = eval_samples(args.root, args.dataset), args.num_disparities or 128
        if args.limit:
            samples = samples[:args.limit]
        results = baseline_results(samples, cfg, args.dataset, not args.no_progress, nd)
    except Flow2StereoError as e:
        print(f"baselines: error: {e}", file=sys.stderr)
        return 2
    rows = [(ROW_NAMES[k], r) for k, r in results.items()]
    print(format_table(rows, title=f"Classical baselines: {args.dataset}"))
    if args.out:
        paths = write_all(args.out, f"baselines_{args.dataset}", rows, title=args.dataset)
        print("wrote " + ", ".join(sorted(paths.values())))
    return 0


if __name__ == "__main__":
    sys.exit(main())
