"""Where the student gains: flow EPE on non-occluded, in-frame occluded and out-of-frame pixels.

    python -m tools.occlusion_breakdown --world runs/warm_fp32/world MODEL [MODEL ...]
        [--out runs/stage2/occlusion_breakdown.json]

The paper's stage-2 proxy that makes the largest difference, the random crop, hallucinates
*out-of-frame* occlusions: a pixel whose match leaves the patch keeps the teacher's full-image
flow as its target.  KITTI's occluded pixels are mostly of that kind (the camera moves forward,
the image border moves out of view).  This tool splits the evaluation pairs' occluded pixels
(``flow_occ`` valid, ``flow_noc`` not) by where the ground-truth match lands:

* ``out-of-frame``: ``p + w(p)`` outside the image (the crop proxy's case);
* ``in-frame``: inside it, i.e. hidden behind another surface (an independently moving object).

and reports each model's EPE on ``noc``, ``occ-in-frame``, ``occ-out-of-frame`` with the share of
each region, at the evaluation config of the MODEL's run (test-time resizing as
``flow2stereo eval``).  Each MODEL is anything ``load_model`` reads (a run folder, a checkpoint).
"""
from __future__ import annotations

import argparse
import os
import sys

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")

from flow2stereo_tf.data.datasets import eval_samples  # noqa: E402
from flow2stereo_tf.demo.records import write_record  # noqa: E402
from flow2stereo_tf.evaluation.loop import model_flow_fn, pair_predictor  # noqa: E402
from flow2stereo_tf.networks import load_model  # noqa: E402
from flow2stereo_tf.storage import config_near  # noqa: E402
from tools.lab.occlusion_breakdown import breakdown  # noqa: E402


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("models", nargs="+")
    p.add_argument("--world", required=True, help="the synthetic world's root")
    p.add_argument("--out", default="")
    args = p.parse_args(argv)

    scenes = [s.load() for s in eval_samples(args.world, "synthetic")]  # read once, for all models
    rows = []
    for path in args.models:
        flow_fn = model_flow_fn(load_model(path), config_near(path).eval)
        row = {"model": os.path.abspath(path), "regions": breakdown(pair_predictor(flow_fn), scenes)}
        rows.append(row)
        print(os.path.basename(os.path.normpath(path)) + "  " + "  ".join(
            f"{r} {v['EPE']:.3f} ({100 * v['share']:.1f} %)" for r, v in row["regions"].items()),
            flush=True)
    if args.out:
        write_record(args.out, {"world": os.path.abspath(args.world), "models": rows}, argv,
                     allow_nan=True)


if __name__ == "__main__":
    sys.exit(main())
