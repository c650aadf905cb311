#!/usr/bin/env python
"""bf16 against float32 inference of the same model on the TF1 goldens' inputs.

    python -m tools.experiments.bf16_inference [--golden tests/data/tf1_golden] [--policies mixed_bfloat16]
        [--json OUT]

The model is the goldens' checkpoint (``ddflow_ckpt``: DDFlow's network with the seeded random
weights the TF1 goldens were made with).  For each golden case (``ddflow_128x256``,
``ddflow_100x200``) and direction (img1 -> img2, img2 -> img1) the flow of every output is
predicted under float32 and under each policy with the same weights; recorded: max and mean
|difference| of the flow per output (px), the mean |flow|, and the float32 model's max
difference to the TF1 golden (the scale of "the same").  ``--pieces none`` builds the 16-bit
network without the float32 flow path too (``networks.precision``), for comparison: its
rows are named ``POLICY/none``.
"""
from __future__ import annotations

import argparse
import os
import sys

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")

import keras  # noqa: E402
import numpy as np  # noqa: E402
import tensorflow as tf  # noqa: E402

from flow2stereo_tf.networks.pwc_net import OUTPUT_KEYS, PWCFlow  # noqa: E402
from flow2stereo_tf.networks.tf1_checkpoint import load_tf1_checkpoint  # noqa: E402

CASES = ("ddflow_128x256", "ddflow_100x200")


def build(policy: str, source, pieces) -> PWCFlow:
    keras.mixed_precision.set_global_policy(policy)
    try:
        model = PWCFlow(float32_flow_path=pieces)
        model.set_weights(source.get_weights())
        return model
    finally:
        keras.mixed_precision.set_global_policy("float32")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--golden", default=os.path.join("tests", "data", "tf1_golden"))
    p.add_argument("--policies", default="mixed_bfloat16")
    p.add_argument("--pieces", default="all,none",
                   help="comma-separated float32-piece settings of the 16-bit networks (all, none, a+b)")
    p.add_argument("--json", default="")
    args = p.parse_args(argv)
    source = load_tf1_checkpoint(os.path.join(args.golden, "ddflow_ckpt", "model"))
    reference = build("float32", source, True)
    policies = [x for x in args.policies.split(",") if x]
    settings = [x for x in args.pieces.split(",") if x]
    models = {(pol if piece == "all" else f"{pol}/{piece}"): build(pol, source, piece.replace("+", ","))
              for pol in policies for piece in settings}
    record = {"what": "tools/experiments/bf16_inference.py: flow of the goldens' checkpoint under float32 and "
                      "16-bit policies on the TF1 goldens' inputs",
              "checkpoint": "tests/data/tf1_golden/ddflow_ckpt (seeded random weights)",
              "float32_pieces": settings, "cases": {}}
    for case in CASES:
        i1 = np.load(os.path.join(args.golden, case, "img1.npy"))[None].astype(np.float32)
        i2 = np.load(os.path.join(args.golden, case, "img2.npy"))[None].astype(np.float32)
        for direction, (a, b) in (("fw", (i1, i2)), ("bw", (i2, i1))):
            ref = {k: v.numpy() for k, v in reference([tf.constant(a), tf.constant(b)]).items()}
            golden = np.load(os.path.join(args.golden, case, f"flow_{direction}_full_res.npy"))
            entry = {"size": list(i1.shape[1:3]),
                     "float32_vs_tf1_golden_full_res_max_px": float(np.abs(ref["full_res"] - golden).max()),
                     "mean_abs_flow_px": {k: float(np.abs(ref[k]).mean()) for k in output_keys(ref)}}
            for pol, model in models.items():
                out = {k: v.numpy() for k, v in model([tf.constant(a), tf.constant(b)]).items()}
                entry[pol] = {k: {"max_px": float(np.abs(out[k] - ref[k]).max()),
                                  "mean_px": float(np.abs(out[k] - ref[k]).mean())} for k in output_keys(ref)}
                d = entry[pol]["full_res"]
                print(f"{case} {direction} {pol}: full_res max {d['max_px']:.4g} px, mean "
                      f"{d['mean_px']:.4g} px (mean |flow| {entry['mean_abs_flow_px']['full_res']:.3g} px; "
                      f"float32 vs TF1 max {entry['float32_vs_tf1_golden_full_res_max_px']:.2g})", flush=True)
            record["cases"][f"{case}_{direction}"] = entry
    if args.json:
        from flow2stereo_tf.demo.records import write_record
        write_record(args.json, record)
    return 0


def output_keys(outputs) -> tuple:
    """The model's output keys present in ``outputs``, in order."""
    return tuple(k for k in OUTPUT_KEYS if k in outputs)


if __name__ == "__main__":
    sys.exit(main())
