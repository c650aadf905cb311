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
16-bit grey (d * 256), all pixels valid (dense); d = ``views.disparity_from_flow`` of the
left -> right map.  Each dataset's layout is its ``submission`` entry in ``data/datasets.py``
(``synthetic`` uses the 2015 layout).  The command is ``flow2stereo submit`` (cli/submit.py).
"""
from __future__ import annotations

import os
import zipfile
from typing import Dict, Iterable, Optional

import numpy as np

from flow2stereo_tf.data.datasets import SubmissionLayout, dataset_names, get_dataset
from flow2stereo_tf.data.io import write_disp_png, write_flow_png
from flow2stereo_tf.errors import DataError
from flow2stereo_tf.evaluation.loop import FlowFn, model_flow_fn, progress_bar
from flow2stereo_tf.views import disparity_from_flow


def submission_layout(dataset: str) -> SubmissionLayout:
    """The registry's submission layout of ``dataset``; DataError if it has none."""
    layout = get_dataset(dataset).submission
    if layout is None:
        raise DataError(f"dataset {dataset!r} has no benchmark submission layout "
                        f"(known: {', '.join(dataset_names(submission=True))})")
    return layout


def submission_paths(out_dir: str, dataset: str, name: str) -> Dict[str, str]:
    """The flow and disparity PNG paths of one scene, e.g. OUT/flow/000005_10.png."""
    layout = submission_layout(dataset)
    return {"flow": os.path.join(out_dir, layout.flow_folder, f"{name}_10.png"),
            "disp": os.path.join(out_dir, layout.disparity_folder, f"{name}_10.png")}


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
    if stereo_fn == "same":
        stereo_fn = flow_fn
    samples = list(samples)
    if not samples:
        raise DataError(f"no {dataset} test samples to submit")
    layout = submission_layout(dataset)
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
            write_disp_png(paths["disp"], disparity_from_flow(flow_lr).numpy()[..., 0])
            wrote["disp"] += 1
    result: Dict[str, str] = {}
    for kind, folder, zip_name in (("flow", layout.flow_folder, "flow"),
                                   ("disp", layout.disparity_folder, "stereo")):
        if wrote[kind]:
            path = os.path.join(out_dir, folder)
            result[f"{kind}_dir"] = path
            if make_zips:
                result[f"{zip_name}_zip"] = _zip_folder(
                    path, os.path.join(out_dir, f"{dataset}_{zip_name}.zip"), layout.zip_keeps_folder)
    return result


def submit_model(model, samples: Iterable, out_dir: str, dataset: str, config_eval=None,
                 progress: bool = True) -> Dict[str, str]:
    """write_submission with the model at the evaluation's inference size and resizing."""
    return write_submission(model_flow_fn(model, config_eval), samples, out_dir, dataset,
                            progress=progress)
