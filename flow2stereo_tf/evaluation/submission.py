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

``OUT/submission.json`` records what made it (``made_by``: the model's identity, the dataset and
inference settings, the test frames' digests).  Every test scene must have its frames, and the
zips hold exactly this run's PNGs (an earlier submission's into the same folder are removed).
"""
from __future__ import annotations

import io
import os
import zipfile
from typing import Callable, Dict, Iterable, Optional

import numpy as np

from flow2stereo_tf.atomic import make_folder, write_bytes, write_json
from flow2stereo_tf.config import EvalConfig
from flow2stereo_tf.data.datasets import SubmissionLayout, dataset_names, get_dataset
from flow2stereo_tf.data.io import write_disp_png, write_flow_png
from flow2stereo_tf.errors import DataError
from flow2stereo_tf.evaluation.loop import FlowFn, model_flow_fn, progress_bar
from flow2stereo_tf.made_by import made_by
from flow2stereo_tf.storage.names import SUBMISSION_RECORD_FILENAME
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


def _zip_files(paths, zip_path: str, keep_folder: bool) -> str:
    """The zip of exactly ``paths`` (this run's PNGs, never a folder listing that could hold an
    earlier run's), encoded in memory and written atomically."""
    encoded = io.BytesIO()
    with zipfile.ZipFile(encoded, "w", zipfile.ZIP_DEFLATED) as z:
        for path in sorted(paths):
            name = os.path.basename(path)
            z.write(path, f"{os.path.basename(os.path.dirname(path))}/{name}" if keep_folder else name)
    return write_bytes(zip_path, encoded.getvalue(), "submission zip")


# The frames each result needs: (sample key, in words).
_NEEDS = {"flow": ("image_3", "left frame 11"), "disp": ("image_2", "right frame 10")}


def _refuse_missing_frames(samples, dataset: str, kinds) -> None:
    """DataError naming the test scenes that lack a frame a result needs: the benchmark scores
    every test scene, so a submission without one is no submission."""
    missing = [f"{s.name} ({_NEEDS[k][1]})" for s in samples for k in kinds if not s.paths.get(_NEEDS[k][0])]
    if missing:
        more = f" ... ({len(missing)} in all)" if len(missing) > 3 else ""
        raise DataError(f"{dataset} test scenes without a frame their result needs: {', '.join(missing[:3])}"
                        f"{more}; a submission needs every test scene's result: restore the frames")


def _remove_earlier_results(folders, keep, log) -> None:
    """Remove the result PNGs (``SSSSSS_10.png``) in ``folders`` that this run does not write:
    an earlier submission's, which would otherwise go into the zips beside this one's."""
    stale = sorted(os.path.join(f, n) for f in folders if os.path.isdir(f) for n in os.listdir(f)
                   if n.endswith("_10.png") and os.path.join(f, n) not in keep)
    for path in stale:
        os.remove(path)
    if stale and log:
        log(f"submit: removed {len(stale)} result PNG(s) of an earlier submission that this test set "
            f"does not have (e.g. {stale[0]})")


def write_submission(flow_fn: Optional[FlowFn], samples: Iterable, out_dir: str,
                     dataset: str, stereo_fn: Optional[FlowFn] = "same",
                     make_zips: bool = True, progress: bool = True, record: Optional[dict] = None,
                     log: Optional[Callable[[str], None]] = None) -> Dict[str, str]:
    """Run the predictors on test samples and write the benchmark folders and zips.

    flow_fn(left_t, left_t1) -> [H,W,2]; stereo_fn(left_t, right_t) -> [H,W,2]
    (``"same"`` = flow_fn, None = no stereo).  Returns {"flow_dir", "disp_dir",
    "flow_zip", "stereo_zip"} for what was written.  Every test scene must have the frames
    its results need (DataError naming those that do not, before anything is written); result
    PNGs of an earlier submission into ``out_dir`` that this one does not write are removed.
    ``record`` (a ``made_by`` record) is written last as ``out_dir``'s submission.json; an
    earlier one is removed first, so a run cut short leaves none.
    """
    if stereo_fn == "same":
        stereo_fn = flow_fn
    samples = list(samples)
    if not samples:
        raise DataError(f"no {dataset} test samples to submit")
    layout = submission_layout(dataset)
    kinds = [k for k, fn in (("flow", flow_fn), ("disp", stereo_fn)) if fn is not None]
    _refuse_missing_frames(samples, dataset, kinds)
    outputs = {k: [submission_paths(out_dir, dataset, s.name)[k] for s in samples] for k in kinds}
    folders = {"flow": os.path.join(out_dir, layout.flow_folder),
               "disp": os.path.join(out_dir, layout.disparity_folder)}
    record_path = os.path.join(out_dir, SUBMISSION_RECORD_FILENAME)
    if os.path.lexists(record_path):
        os.remove(record_path)
    _remove_earlier_results([folders[k] for k in kinds], {p for k in kinds for p in outputs[k]}, log)
    for k in kinds:
        make_folder(folders[k])
    for sample in progress_bar(samples, progress, f"submission {dataset}"):
        d = sample.load()
        paths = submission_paths(out_dir, dataset, sample.name)
        if "flow" in kinds:
            write_flow_png(paths["flow"], flow_fn(d["image_1"], d["image_3"]))
        if "disp" in kinds:
            flow_lr = np.asarray(stereo_fn(d["image_1"], d["image_2"]))
            write_disp_png(paths["disp"], disparity_from_flow(flow_lr).numpy()[..., 0])
    result: Dict[str, str] = {}
    for kind, zip_name in (("flow", "flow"), ("disp", "stereo")):
        if kind in kinds:
            result[f"{kind}_dir"] = folders[kind]
            if make_zips:
                result[f"{zip_name}_zip"] = _zip_files(
                    outputs[kind], os.path.join(out_dir, f"{dataset}_{zip_name}.zip"), layout.zip_keeps_folder)
    if record is not None:
        write_json(record_path, record)
    return result


def submission_inputs(samples: Iterable) -> list:
    """The frames a submission reads, in order: each scene's left 10, right 10 and left 11."""
    return [s.paths[k] for s in samples for k in ("image_1", "image_2", "image_3") if s.paths.get(k)]


def submit_model(model, samples: Iterable, out_dir: str, dataset: str, config_eval=None,
                 progress: bool = True, identity: Optional[dict] = None,
                 log: Optional[Callable[[str], None]] = None) -> Dict[str, str]:
    """write_submission with the model at the evaluation's inference size and resizing, recording
    what made it (``identity``: ``storage.model_identity`` of the model, or None)."""
    cfg = config_eval if config_eval is not None else EvalConfig()
    samples = list(samples)
    settings = {"dataset": dataset, "height": cfg.height, "width": cfg.width, "resize_method": cfg.resize_method}
    _refuse_missing_frames(samples, dataset, ("flow", "disp"))  # before the inputs are read
    return write_submission(model_flow_fn(model, cfg), samples, out_dir, dataset, progress=progress,
                            record=made_by(identity, settings, submission_inputs(samples)), log=log)
