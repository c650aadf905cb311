"""``flow2stereo submit``: write the KITTI test-set submission folders and zips of a checkpoint.

Example::

    flow2stereo submit --dataset kitti2015 --root /data/kitti --checkpoint runs/student --out sub/

predicts flow (frame 10 -> 11) and disparity (left -> right, d = max(-u, 0)) for every
``testing`` scene at the ``[eval]`` size and resizing of ``--config`` (default 384x1280,
bilinear) and writes the benchmark's folders and zips (evaluation/submission.py).
"""
from __future__ import annotations

import argparse
import sys

from flow2stereo_tf.cli.options import (
    add_checkpoint,
    add_config,
    add_dataset,
    add_no_progress,
    add_overrides,
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_dataset(parser, "benchmark whose test set to submit: %(choices)s", submission=True)
    add_checkpoint(parser)
    parser.add_argument("--out", required=True, metavar="DIR",
                        help="folder for the result PNGs and the zips to upload")
    add_config(parser, "INI file whose [eval] section sets the inference size and resizing")
    add_overrides(parser)
    add_no_progress(parser)


def run(args: argparse.Namespace) -> int:
    from flow2stereo_tf.atomic import check_out_dir
    from flow2stereo_tf.config import Config, parse_overrides
    from flow2stereo_tf.data.datasets import test_samples
    from flow2stereo_tf.evaluation.submission import submit_model
    from flow2stereo_tf.networks.model_io import load_two_frame_model
    from flow2stereo_tf.storage.identity import model_identity

    config = (Config.from_ini(args.config) if args.config else Config()).override(
        parse_overrides(args.overrides), source="--set")
    check_out_dir(args.out)
    samples = test_samples(args.root, args.dataset)
    paths = submit_model(load_two_frame_model(args.checkpoint, "submit"), samples, args.out, args.dataset,
                         config.eval, progress=not args.no_progress, identity=model_identity(args.checkpoint),
                         log=lambda line: print(line, file=sys.stderr))
    for key, path in paths.items():
        print(f"{key:10s} {path}")
    return 0
