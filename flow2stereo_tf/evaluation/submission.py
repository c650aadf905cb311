"""KITTI benchmark submission folders (and the zip files to upload).

Layouts, from the devkit readmes (results for the left image of frame 10 of
every test scene, in the ground truth's PNG format, named ``SSSSSS_10.png``):

* KITTI 2015 (stereo, flow, scene flow 2015): one zip whose root holds
  ``disp_0/`` (stereo) and/or ``flow/`` (optical flow).  We write
  ``OUT/disp_0/`` and ``OUT/flow/`` and the zips ``kitti2015_stereo.zip``
  (``disp_0/...``) and ``kitti2015_flow.zip`` (``flow/...``).  The scene-flow
  benchmark also needs ``disp_1`` (frame-11 disparity in frame 10), which a
  flow/stereo model does not give directly, so it is not written.
* KITTI 2012 (stereo 2012, flow 2012): a separate zip per benchmark with the
  PNGs **in the zip's root folder**.  We write ``OUT/disp/`` and ``OUT/flow/``
  and zip each folder's files flat: ``kitti2012_stereo.zip``,
  ``kitti2012_flow.zip``.

Flow PNGs are 16-bit RGB (u*64 + 2^15, v*64 + 2^15, valid = 1), disparity PNGs
16-bit grey (d * 256), all pixels valid (dense); d = max(-u, 0) of the
left -> right map.  ``synthetic`` uses the 2015 layout.
"""
from __future__ import annotations

import argparse
import os
import sys
import zipfile
from typing import Callable, Dict, Iterable, Optional

import numpy as np

from flow2stereo_tf.errors import DataError

FlowFn = Callable[[np.ndarray, np.ndarray], np.ndarray]

# dataset -> (flow folder, disparity folder, zip keeps the folder name?)
LAYOUTS = {"kitti2015": ("flow", "disp_0", True),
           "synthetic": ("flow", "disp_0", True),
           "kitti2012": ("flow", "disp", False)}


def submission_paths(out_dir: str, dataset: str, name: str) -> Dict[str, str]:
    """The flow and disparity PNG paths of one scene, e.g. OUT/flow/000005_10.png."""
    if dataset not in LAYOUTS:
        raise DataError(f"unknown dataset {dataset!r} (known: {', '.join(LAYOUTS)})")
    flow_dir, disp_dir, _ = LAYOUTS[dataset]
    return {"flow": os.path.join(out_dir, flow_dir, f"{name}_10.png"),
            "disp": os.path.join(out_dir, disp_dir, f"{name}_10.png")}


def _zip_folder(folder: str, zip_path: str, keep_folder: bool) -> str:
    files = sorted(f for f in os.listdir(folder) if f.endswith(".png"))
    with zipfile.ZipFile(zip_path, "w", zipfile.ZIP_DEFLATED) as z:
        for f in files:
            arc = f"{os.path.basename(folder)}/{f}" if keep_folder else f
            z.write(os.path.join(folder, f), arc)
    return zip_path


def write_submission(flow_fn: Optional[FlowFn], samples: Iterable, out_dir: str,
                     dataset: str, stereo_fn: Optional[FlowFn] = "same",
                     make_zips: bool = True, progress: bool = True) -> Dict[str, str]:
    """Run the predictors on test samples and write the benchmark folders and zips.

    flow_fn(left_t, left_t1) -> [H,W,2]; stereo_fn(left_t, right_t) -> [H,W,2]
    (``"same"`` = flow_fn, None = no stereo).  Returns {"flow_dir", "disp_dir",
    "flow_zip", "stereo_zip"} for what was written.
    """
    from flow2stereo_tf.data.io import write_disp_png, write_flow_png
    from flow2stereo_tf.evaluation.loop import progress_bar
    if stereo_fn == "same":
        stereo_fn = flow_fn
    samples = list(samples)
    if not samples:
        raise DataError(f"no {dataset} test samples to submit")
    flow_dir, disp_dir, keep = LAYOUTS.get(dataset, (None, None, None))
    if flow_dir is None:
        raise DataError(f"unknown dataset {dataset!r} (known: {', '.join(LAYOUTS)})")
    wrote = {"flow": 0, "disp": 0}
    for sample in progress_bar(samples, progress, f"submission {dataset}"):
        d = sample.load()
        paths = submission_paths(out_dir, dataset, sample.name)
        if flow_fn is not None and d.get("image_3") is not None:
            os.makedirs(os.path.dirname(paths["flow"]), exist_ok=True)
            write_flow_png(paths["flow"], flow_fn(d["image_1"], d["image_3"]))
            wrote["flow"] += 1
        if stereo_fn is not None and d.get("image_2") is not None:
            flow_lr = np.asarray(stereo_fn(d["image_1"], d["image_2"]))
            os.makedirs(os.path.dirname(paths["disp"]), exist_ok=True)
            write_disp_png(paths["disp"], np.maximum(-flow_lr[..., 0], 0.0))
            wrote["disp"] += 1
    result: Dict[str, str] = {}
    for kind, folder, zip_name in (("flow", flow_dir, "flow"), ("disp", disp_dir, "stereo")):
        if wrote[kind]:
            path = os.path.join(out_dir, folder)
            result[f"{kind}_dir"] = path
            if make_zips:
                result[f"{zip_name}_zip"] = _zip_folder(
                    path, os.path.join(out_dir, f"{dataset}_{zip_name}.zip"), keep)
    return result


def submit_model(model, samples: Iterable, out_dir: str, dataset: str, config_eval=None,
                 progress: bool = True) -> Dict[str, str]:
    """write_submission with the model at the evaluation's inference size and resizing."""
    from flow2stereo_tf.evaluation.loop import model_flow_fn
    return write_submission(model_flow_fn(model, config_eval), samples, out_dir, dataset,
                            progress=progress)


def main(argv=None) -> int:
    """``python -m flow2stereo_tf.evaluation.submission --dataset kitti2015 --root R --checkpoint C --out O``."""
    parser = argparse.ArgumentParser(description="write KITTI test-set submission folders and zips")
    parser.add_argument("--dataset", required=True, choices=sorted(LAYOUTS))
    parser.add_argument("--root", required=True)
    parser.add_argument("--checkpoint", required=True)
    parser.add_argument("--out", required=True)
    parser.add_argument("--config", default=None, help="INI file with an [eval] section")
    args = parser.parse_args(argv)
    from flow2stereo_tf import load_model
    from flow2stereo_tf.config import Config
    from flow2stereo_tf.data.kitti import test_samples
    from flow2stereo_tf.errors import Flow2StereoError
    try:
        cfg = (Config.from_ini(args.config) if args.config else Config()).eval
        paths = submit_model(load_model(args.checkpoint), test_samples(args.root, args.dataset),
                             args.out, args.dataset, cfg)
    except Flow2StereoError as e:
        print(f"submission: error: {e}", file=sys.stderr)
        return 2
    for k, v in paths.items():
        print(f"{k:10s} {v}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
