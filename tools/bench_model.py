"""Forward time of PWCFlow and the throughput it achieves, next to this machine's conv ceiling.

Usage: python tools/bench_model.py [--repeats N] [--sizes 384x1280,320x896] [--no-train-step]

Every number in the printed table is measured in this one run (the machine is
shared and noisy: compare ratios within a table, not across runs).  Also times
one stage-1 training step (12 pairs) with the shared pyramid versus 12
independent two-image calls, when the stage-1 code is available.
"""
from __future__ import annotations

import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import numpy as np  # noqa: E402
import tensorflow as tf  # noqa: E402

from benchlib import (conv_ceiling_gflops, device_description, median_ms, print_table,  # noqa: E402
                      pwc_flops)

import flow2stereo_tf as f2s  # noqa: E402


def forward_rows(sizes, repeats, implementations):
    rows = []
    for impl in implementations:
        model = f2s.PWCFlow(correlation=impl)
        fn = tf.function(lambda a, b: model([a, b])["full_res"])
        for h, w in sizes:
            a = tf.random.uniform([1, h, w, 3])
            b = tf.random.uniform([1, h, w, 3])
            ms = median_ms(lambda: fn(a, b), repeats)
            gflop = pwc_flops(h, w) / 1e9
            rows.append((f"forward {h}x{w} b1 ({impl})", f"{ms:.1f}", f"{gflop:.1f}",
                         f"{gflop / (ms / 1e3):.0f}"))
    return rows


def train_step_rows(sizes, repeats):
    """Stage-1 step, shared pyramid vs 12 separate calls: the same rows as tools/bench.py."""
    from argparse import Namespace
    from bench import stage1_rows
    rows, _ = stage1_rows(Namespace(checkpoint="", repeats=repeats, train_size=sizes[0]), sizes)
    return rows


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--sizes", default="384x1280,320x896")
    p.add_argument("--train-sizes", default="320x896,64x192")
    p.add_argument("--correlations", default="matmul,shifted,extract_patches")
    p.add_argument("--no-train-step", action="store_true")
    args = p.parse_args()
    parse = lambda s: [tuple(int(v) for v in x.split("x")) for x in s.split(",") if x]
    print(f"device: {device_description()}; TF {tf.__version__}")
    ceiling = conv_ceiling_gflops(repeats=args.repeats)
    rows = [("fp32 3x3 conv [4,96,320,64]->128 (ceiling)", "", "", f"{ceiling:.0f}")]
    rows += forward_rows(parse(args.sizes), args.repeats, args.correlations.split(","))
    print_table(["what", "ms (median)", "GFLOP", "GFLOP/s"], rows)
    if not args.no_train_step:
        print_table(["what", "ms (median)", "GFLOP/s", "note"],
                    train_step_rows(parse(args.train_sizes), args.repeats))
    fwd = [r for r in rows if r[0].startswith("forward 384x1280")]
    if fwd:
        best = max(float(r[3]) for r in fwd)
        print(f"best 384x1280 forward reaches {best / ceiling:.0%} of the conv ceiling measured above")


if __name__ == "__main__":
    main()
