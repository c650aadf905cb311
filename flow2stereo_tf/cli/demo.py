"""``flow2stereo demo``: the whole pipeline on the embedded synthetic world, in one folder.

How long it takes depends on the CPU (docs/performance.md, "Measured on"); --quick is a smoke run of the same steps.

TensorFlow is imported only when the command runs, so that ``flow2stereo --help`` stays fast.
"""
from __future__ import annotations

import argparse

DEFAULT_OUT = "flow2stereo_demo"
DURATION = ("How long it takes depends on the CPU; the recorded runs are in the 'Measured on' "
            "table of docs/performance.md. --quick is a smoke run of the same steps (a tiny world, a few training steps).")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description = f"{parser.description or 'the whole pipeline on the synthetic world'}. {DURATION}"
    parser.add_argument("--out", default=DEFAULT_OUT,
                        help=f"output folder (default: ./{DEFAULT_OUT}); re-running resumes")
    parser.add_argument("--quick", action="store_true",
                        help="a smoke run of every step (tiny world, a few training steps)")
    parser.add_argument("--seed", type=int, default=0)


def run(args: argparse.Namespace) -> int:
    from flow2stereo_tf.atomic import check_out_dir
    check_out_dir(args.out)
    from flow2stereo_tf.demo.run import run_demo
    run_demo(args.out, "quick" if args.quick else "default", args.seed)
    return 0
