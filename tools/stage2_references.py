"""Stage 2's fill references: a teacher's confident flow, filled without learning anything.

    python -m tools.stage2_references --world runs/warm_teacher/world \
        --teacher L_p=runs/warm_teacher/teacher [--teacher ...] --out runs/stage2

For each teacher, each fill method (``evaluation.fill``: the nearest confident pixel, OpenCV
Navier-Stokes inpainting) is evaluated on the world's KITTI-style pairs like a model (flow left t ->
left t+1, stereo left -> right), with the occluded pixels split into in frame / out of frame
(``tools/occlusion_breakdown.py``); ``ground truth`` is the same fill applied to the ground
truth's non-occluded flow and disparity (the headroom the visible motion leaves).  Rows go to
``OUT/fills_<teacher>.json``; ``tools/stage2_variants.py --out OUT`` gathers them into the
record's ``"fills"`` list.  Done rows are kept on a re-run.
"""
from __future__ import annotations

import argparse
import os
import sys

import numpy as np

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")

from flow2stereo_tf.atomic import read_json, write_json  # noqa: E402
from flow2stereo_tf.config import Config, parse_size  # noqa: E402
from flow2stereo_tf.data.datasets import eval_samples  # noqa: E402
from flow2stereo_tf.demo.logger import logger  # noqa: E402
from flow2stereo_tf.demo.provenance import provenance  # noqa: E402
from flow2stereo_tf.evaluation.loop import evaluate_samples, pair_predictor  # noqa: E402
from flow2stereo_tf.networks.model_io import load_model  # noqa: E402
from tools.lab.occlusion_breakdown import breakdown  # noqa: E402
from tools.lab.options import named_path  # noqa: E402
from tools.lab.stage2_references import FILL_METHODS, fill, filled_teacher_predictor  # noqa: E402

log = logger("references")


def ground_truth_fill_predictor(method):
    """The per-sample predictor of each pair's ground truth, its non-occluded pixels kept and
    the rest filled by ``method`` (stereo: the flow (-d, 0) of the filled disparity)."""
    def predict(d, kind):
        if kind == "flow":
            return fill(d["flow_gt"], d["flow_valid_noc"] & d["flow_valid_occ"], method)
        disp = fill(d["disp_gt"][..., None], d["disp_valid_noc"] & d["disp_valid_occ"], method)
        return np.concatenate([-disp, np.zeros_like(disp)], axis=-1)
    return predict


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--world", required=True)
    p.add_argument("--teacher", type=named_path, action="append", default=[],
                   help="NAME=RUN_FOLDER (repeatable)")
    p.add_argument("--out", required=True, help="the stage-2 folder of tools/stage2_variants.py")
    p.add_argument("--methods", default=",".join(FILL_METHODS))
    p.add_argument("--eval-size", type=lambda t: parse_size(t, "--eval-size"), default=(0, 0),
                   help="the teacher's inference size HxW (default: the frame padded to 64); "
                        "tools.stage2_variants --scale kitti_geometry evaluates at 64x256")
    args = p.parse_args(argv)
    samples = eval_samples(args.world, "synthetic")
    scenes = [s.load() for s in samples]
    cfg = Config().override({"eval.height": args.eval_size[0], "eval.width": args.eval_size[1]})
    os.makedirs(args.out, exist_ok=True)
    jobs = [("ground truth", None)] + args.teacher
    for name, run in jobs:
        path = os.path.join(args.out, f"fills_{name.replace('+', '_').replace(' ', '_')}.json")
        rows = read_json(path, [])
        done = {r["method"] for r in rows}
        model = load_model(run) if run else None
        for method in args.methods.split(","):
            if method in done:
                continue
            if model is None:
                predict = ground_truth_fill_predictor(method)
            else:
                predict = pair_predictor(filled_teacher_predictor(
                    model, cfg.eval, method, cfg.loss.occ_alpha1, cfg.loss.occ_alpha2))
            metrics = evaluate_samples(predict, samples, cfg.eval, dataset="synthetic",
                                       progress=False, label=f"{name} + {method} fill")
            rows.append({"teacher": name, "checkpoint": os.path.abspath(run) if run else None,
                         "method": method, "flow": metrics["flow"], "stereo": metrics["stereo"],
                         "occlusion_split": breakdown(predict, scenes),
                         "provenance": provenance(argv)})
            log(f"{name} + {method}: flow EPE-all {metrics['flow']['EPE-all']:.3f}, EPE-occ "
                f"{metrics['flow']['EPE-occ']:.3f}, D1-all {metrics['stereo']['D1-all']:.2f} %")
            write_json(path, rows)


if __name__ == "__main__":
    sys.exit(main())
