"""``flow2stereo generate-targets``: run a trained teacher on the full training images and
write its 12 flows and confidence maps per 4-view sample (stage 2, offline mode).

Example::

    flow2stereo generate-targets --checkpoint runs/teacher --config configs/stage2_v3.ini \\
        --set data.root=/data/kitti2012,/data/kitti2015 --out targets/teacher

The samples are those of ``[data] root`` / ``splits``; the output folder defaults to
``[self_supervision] targets_dir``.  Re-running resumes: complete files are skipped.  Each file
records its teacher (checkpoint, step, sha256 of the weights); a folder another teacher filled
is refused unless ``--overwrite`` recomputes it (as it does a folder of the older .npz
format).
Format: :mod:`flow2stereo_tf.training.stage2.targets` and docs/stage2.md.
"""
from __future__ import annotations

import argparse
import sys

from flow2stereo_tf.cli.options import (
    add_checkpoint,
    add_config,
    add_no_progress,
    add_overrides,
)
from flow2stereo_tf.errors import ConfigError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_checkpoint(parser, "the stage-1 teacher: run folder, model folder, TF2 or TF1 checkpoint",
                   metavar="TEACHER")
    add_config(parser, "config with [data] root/splits and [loss] occ_alpha1/2 "
                       "(and [self_supervision] targets_dir unless --out is given)", required=True)
    parser.add_argument("--out", metavar="DIR", help="targets folder (default: [self_supervision] targets_dir)")
    add_overrides(parser)
    parser.add_argument("--overwrite", action="store_true",
                        help="recompute every sample (default: skip complete files; refuse files "
                             "another teacher made)")
    parser.add_argument("--limit", type=int, metavar="N", help="only the first N samples (for a quick look)")
    add_no_progress(parser)


def run(args: argparse.Namespace) -> int:
    from flow2stereo_tf.config import Config, parse_overrides

    config = Config.from_ini(args.config).override(parse_overrides(args.overrides), source="--set")
    out_dir = args.out or config.self_supervision.targets_dir
    if not out_dir:
        raise ConfigError("no output folder: give --out DIR or set [self_supervision] targets_dir")
    if not config.data.root:
        raise ConfigError("[data] root is empty: --set data.root=/data/kitti")
    if args.limit is not None and args.limit < 1:
        raise ConfigError(f"--limit must be >= 1, got {args.limit}")
    from flow2stereo_tf.atomic import check_out_dir
    check_out_dir(out_dir)

    from flow2stereo_tf.data.datasets import find_training_samples
    from flow2stereo_tf.training.stage2.targets import clipped_note, generate_targets_from_checkpoint

    samples = list(find_training_samples(config.data))[:args.limit]
    result = generate_targets_from_checkpoint(
        args.checkpoint, samples, out_dir, alpha1=config.loss.occ_alpha1, alpha2=config.loss.occ_alpha2,
        overwrite=args.overwrite, progress=not args.no_progress)
    print(f"generate-targets: wrote {result['written']}, skipped {result['skipped']} already complete, "
          f"{result['total']} samples in {out_dir}", file=sys.stdout)
    if result["clipped"]:
        print(clipped_note(result["clipped"]), file=sys.stdout)
    return 0
