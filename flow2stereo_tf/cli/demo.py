"""``flow2stereo demo``: the whole pipeline on the embedded synthetic world, in one folder.

About 25-30 minutes on a 2-core CPU without AMX, 10-15 with AMX; ``--quick`` about 6 minutes.

TensorFlow is imported only when the command runs, so that ``flow2stereo --help`` stays fast.
"""
from __future__ import annotations

import argparse

DEFAULT_OUT = "flow2stereo_demo"
DURATION = ("It takes about 25-30 minutes on a 2-core CPU without AMX and 10-15 minutes with AMX; "
            "--quick about 6 minutes.")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description = f"{parser.description or 'the whole pipeline on the synthetic world'}. {DURATION}"
    parser.add_argument("--out", default=DEFAULT_OUT,
                        help=f"output folder (default: ./{DEFAULT_OUT}); re-running resumes")
    parser.add_argument("--quick", action="store_true",
                        help="a smoke run (tiny world, a few steps): about 6 minutes on 2 CPU cores")
    parser.add_argument("--seed", type=int, default=0)


def run(args: argparse.Namespace) -> int:
    from flow2stereo_tf.cli.paths import check_out_dir
    check_out_dir(args.out)
    from flow2stereo_tf.demo import run_demo
    run_demo(args.out, "quick" if args.quick else "default", args.seed)
    return 0
