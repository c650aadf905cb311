"""Discovery of KITTI 2012/2015 files: 4-view training samples and evaluation/test sets.

Training (multi-view extensions, 21 frames ``SSSSSS_00..20.png`` per scene and camera)::

    ROOT/data_scene_flow_multiview/{training,testing}/{image_2,image_3}/   (KITTI 2015)
    ROOT/data_stereo_flow_multiview/{training,testing}/{image_2,image_3}/  (KITTI 2012)

A 4-view sample (scene S, first frame t) is I1 = left t, I2 = right t, I3 = left t+1,
I4 = right t+1, for t in 00..07 and 13..19: every sample touching frames 09-12 is
excluded because frames 10/11 are the benchmark pair (the paper's rule, and exactly
the pairs of TF1's ``train_raw_2015_with_id.txt``).  15 samples per complete scene.

Evaluation (benchmark trees, frames 10/11 only)::

    ROOT/data_scene_flow/training/{image_2,image_3,flow_occ,flow_noc,disp_occ_0,disp_noc_0,
                                   disp_occ_1,disp_noc_1,obj_map}/SSSSSS_10.png   (2015)
    ROOT/data_stereo_flow/training/{colored_0,colored_1,flow_occ,flow_noc,disp_occ,disp_noc}/ (2012)

``ROOT`` may also be the split folder's parent itself (a folder with ``training/`` inside); a
bare tree's content tells 2012 from 2015 (:func:`dataset_by_content`), a tree with a KITTI folder name is that one.
"""
from __future__ import annotations

import os
import re
import warnings
from dataclasses import dataclass, field
from typing import Dict, List, Optional, Sequence, Tuple, Union

import numpy as np

from flow2stereo_tf.data import io
from flow2stereo_tf.errors import DataError
from flow2stereo_tf.views import IMAGE_KEYS

NUM_FRAMES = 21
# First frames t of the 4-view samples (t, t+1): the TF1 pairs (00,01)..(07,08), (13,14)..(19,20).
TRAIN_FIRST_FRAMES: Tuple[int, ...] = tuple(range(0, 8)) + tuple(range(13, 20))

_MULTIVIEW_TREES = (("kitti2015", "data_scene_flow_multiview"), ("kitti2012", "data_stereo_flow_multiview"))
# What tells the benchmarks apart inside a tree: only KITTI 2012 has the grey cameras (image_0/1)
# or keeps its colour frames in colored_0/1; the scene count of each split is the benchmark's own.
_KITTI2012_ONLY_FOLDERS = ("colored_0", "image_0")
_SCENE_COUNTS = {"training": {194: "kitti2012", 200: "kitti2015"},
                 "testing": {195: "kitti2012", 200: "kitti2015"}}
# Camera folders (left, right); some 2012 copies keep the colour frames in colored_0/1.
_CAMERA_FOLDERS = (("image_2", "image_3"), ("colored_0", "colored_1"))
_FRAME_RE = re.compile(r"^(\d{6})_(\d{2})\.png$")

RootArg = Union[str, os.PathLike, Sequence[Union[str, os.PathLike]]]


class IncompleteSceneWarning(UserWarning):
    """A multi-view scene lacks frames; the samples needing them were skipped."""


# --------------------------------------------------------------------------- training samples
@dataclass(frozen=True)
class FourViewSample:
    """One training sample: paths = (I1 left t, I2 right t, I3 left t+1, I4 right t+1)."""

    name: str
    scene: str
    frame: int
    paths: Tuple[str, str, str, str]
    dataset: str = "kitti2015"
    split: str = "training"


@dataclass
class DiscoveryReport:
    """What :func:`find_multiview_samples` found and what it had to skip."""

    trees: List[str] = field(default_factory=list)  # "<dataset>/<split>: <folder>"
    missing_splits: List[str] = field(default_factory=list)  # folders that were asked for but absent
    # "<dataset>/<split>/<scene>" -> missing files, relative to the split folder
    incomplete_scenes: Dict[str, List[str]] = field(default_factory=dict)
    skipped_samples: List[str] = field(default_factory=list)
    num_scenes: int = 0

    def summary(self, max_scenes: int = 10) -> str:
        lines = []
        for key, missing in list(self.incomplete_scenes.items())[:max_scenes]:
            shown = ", ".join(missing[:4]) + (f", ... ({len(missing)} files)" if len(missing) > 4 else "")
            lines.append(f"  {key}: missing {shown}")
        more = len(self.incomplete_scenes) - max_scenes
        if more > 0:
            lines.append(f"  ... and {more} more scene(s)")
        return (f"{len(self.incomplete_scenes)} incomplete scene(s) of {self.num_scenes}; "
                f"{len(self.skipped_samples)} sample(s) skipped:\n" + "\n".join(lines))


class SampleList(list):
    """A list of :class:`FourViewSample` with the discovery ``report`` attached."""

    def __init__(self, items=(), report: Optional[DiscoveryReport] = None):
        super().__init__(items)
        self.report = report if report is not None else DiscoveryReport()


def _as_list(value, name: str) -> List[str]:
    if isinstance(value, (str, os.PathLike)):
        value = [v for v in str(value).split(",")]
    out = [str(v).strip() for v in value if str(v).strip()]
    if not out:
        raise DataError(f"{name} is empty")
    return out


def root_folders(root: RootArg) -> List[str]:
    """The folders of a ``[data] root``: a list, or a comma-separated string of several.

    A string that names an existing folder is that one folder, commas and all
    (``/data/drive 1,2``); only otherwise are its commas separators.
    """
    if isinstance(root, (str, os.PathLike)) and os.path.isdir(str(root).strip()):
        return [str(root).strip()]
    return _as_list(root, "[data] root")


def dataset_by_content(tree: str, counts: bool = True) -> Optional[str]:
    """"kitti2012" or "kitti2015" as the split folders of a multi-view ``tree`` show it (a
    2012-only camera folder; with ``counts``, also a split's scene count being one benchmark's),
    or None when they do not tell (a partial copy, a stand-in); DataError when they contradict
    each other."""
    votes = {}
    for split in ("training", "testing"):
        split_dir = os.path.join(tree, split)
        if not os.path.isdir(split_dir):
            continue
        found = [f for f in _KITTI2012_ONLY_FOLDERS if os.path.isdir(os.path.join(split_dir, f))]
        if found:
            votes[f"{split}/{found[0]}/"] = "kitti2012"
        left_dir, _ = _camera_folders(split_dir)
        count = len(_frames_by_scene(left_dir)) if counts else None
        if count in _SCENE_COUNTS[split]:
            votes[f"{count} {split} scenes"] = _SCENE_COUNTS[split][count]
    if len(set(votes.values())) > 1:
        raise DataError(f"{tree} looks like both KITTI benchmarks: "
                        + ", ".join(f"{why} ({ds})" for why, ds in votes.items()))
    return next(iter(votes.values()), None)


def _tree_dataset(tree: str, named: Optional[str]) -> str:
    """The dataset of a multi-view tree: its content's; the KITTI folder name it has (``named``)
    where the content does not tell, and over a scene count (a synthetic world in the 2015 layout
    may have any number of scenes); DataError where neither tells, or a 2012-only folder sits in
    a tree named 2015."""
    by_content = dataset_by_content(tree, counts=named is None)
    if by_content and named and by_content != named:
        raise DataError(f"{tree}: its content is {by_content}'s but the folder name is {named}'s; "
                        "move it under the right name")
    if by_content or named:
        return by_content or named
    raise DataError(
        f"cannot tell whether {tree} is KITTI 2012 or 2015: no colored_0/ or image_0/ (2012 only) "
        "and no split of a benchmark's scene count (training 194 / 200, testing 195 / 200); "
        "put it in a folder named data_stereo_flow_multiview/ or data_scene_flow_multiview/")


def multiview_trees(root: str) -> List[Tuple[str, str]]:
    """Return [(dataset, tree_folder)] for the multi-view trees under ``root``; the dataset is
    told by the tree's content (:func:`dataset_by_content`), by its KITTI folder name where
    the content does not tell (a partial copy)."""
    if not os.path.isdir(root):
        raise DataError(f"dataset root not found: {root}")
    found = [(_tree_dataset(os.path.join(root, sub), ds), os.path.join(root, sub))
             for ds, sub in _MULTIVIEW_TREES if os.path.isdir(os.path.join(root, sub))]
    if found:
        return found
    if any(os.path.isdir(os.path.join(root, s)) for s in ("training", "testing")):
        base = os.path.basename(os.path.normpath(root))
        named = dict((sub, ds) for ds, sub in _MULTIVIEW_TREES).get(base)
        return [(_tree_dataset(root, named), root)]
    raise DataError(
        f"no KITTI multi-view tree under {root}: expected {root}/data_scene_flow_multiview/ "
        f"(KITTI 2015), {root}/data_stereo_flow_multiview/ (KITTI 2012), or a folder with "
        f"training/ or testing/ directly inside")


def _camera_folders(split_dir: str) -> Tuple[str, str]:
    for left, right in _CAMERA_FOLDERS:
        l_dir, r_dir = os.path.join(split_dir, left), os.path.join(split_dir, right)
        if os.path.isdir(l_dir) and os.path.isdir(r_dir):
            return l_dir, r_dir
    present = [c for pair in _CAMERA_FOLDERS for c in pair if os.path.isdir(os.path.join(split_dir, c))]
    raise DataError(
        f"camera folders missing in {split_dir}: expected image_2/ and image_3/ "
        f"(left and right camera; found {present or 'neither'})")


def _frames_by_scene(folder: str) -> Dict[str, set]:
    scenes: Dict[str, set] = {}
    for fname in os.listdir(folder):
        m = _FRAME_RE.match(fname)
        if m:
            scenes.setdefault(m.group(1), set()).add(int(m.group(2)))
    return scenes


def _scan_split(dataset: str, split: str, split_dir: str, report: DiscoveryReport) -> List[FourViewSample]:
    left_dir, right_dir = _camera_folders(split_dir)
    left, right = _frames_by_scene(left_dir), _frames_by_scene(right_dir)
    scenes = sorted(set(left) | set(right))
    if not scenes:
        raise DataError(f"no frames named SSSSSS_TT.png in {left_dir} or {right_dir}")
    report.num_scenes += len(scenes)
    rel = lambda d, s, t: f"{os.path.basename(d)}/{s}_{t:02d}.png"  # noqa: E731
    samples = []
    for scene in scenes:
        have_l, have_r = left.get(scene, set()), right.get(scene, set())
        missing = [rel(d, scene, t) for t in range(NUM_FRAMES)
                   for d, have in ((left_dir, have_l), (right_dir, have_r)) if t not in have]
        if missing:
            report.incomplete_scenes[f"{dataset}/{split}/{scene}"] = missing
        for t in TRAIN_FIRST_FRAMES:
            name = f"{dataset}_{split}_{scene}_{t:02d}"
            if not all(f in have for have in (have_l, have_r) for f in (t, t + 1)):
                report.skipped_samples.append(name)
                continue
            paths = tuple(os.path.join(d, f"{scene}_{f:02d}.png")
                          for f in (t, t + 1) for d in (left_dir, right_dir))
            # order above is (L t, R t, L t+1, R t+1) = (I1, I2, I3, I4)
            samples.append(FourViewSample(name, scene, t, paths, dataset, split))
    return samples


def _refuse_duplicate_names(samples: Sequence[FourViewSample]) -> None:
    """Sample names are ``<dataset>_<split>_<scene>_<t>`` and the teacher's target files are
    named after them: two samples of one name would share (and overwrite) one target file."""
    first: Dict[str, FourViewSample] = {}
    for s in samples:
        other = first.setdefault(s.name, s)
        if other is not s:
            raise DataError(
                f"sample {s.name} is in two roots, {os.path.dirname(os.path.dirname(other.paths[0]))} "
                f"and {os.path.dirname(os.path.dirname(s.paths[0]))}: their sample names (and "
                "target files) would collide; give each KITTI tree once")


def find_multiview_samples(root: RootArg, splits: Union[str, Sequence[str]] = ("training", "testing"),
                           strict: bool = False) -> SampleList:
    """List the 4-view training samples of every multi-view tree under ``root``.

    Mirrors the TF1 file lists ``DD:dataset/KITTI/train_raw_2015_with_id.txt`` (which held
    the same frames as separate left/right temporal pairs).

    Args:
      root: a folder (or several, as a list or comma-separated string: :func:`root_folders`) holding
        ``data_scene_flow_multiview/`` and/or ``data_stereo_flow_multiview/``, or a tree
        folder with ``training/``/``testing/`` directly inside.
      splits: which split folders to use.  A split absent from a tree is reported (and
        warned about) if another requested split exists; none at all is a DataError.
      strict: raise DataError instead of warning when a scene lacks frames.

    Returns:
      a :class:`SampleList` (sorted by dataset, split, scene, frame) whose ``.report`` lists
      the trees, missing splits, incomplete scenes and skipped samples.
    """
    splits = _as_list(splits, "splits")
    for s in splits:
        if s not in ("training", "testing"):
            raise DataError(f"unknown split {s!r}: use 'training' and/or 'testing'")
    report = DiscoveryReport()
    samples: List[FourViewSample] = []
    for r in root_folders(root):
        for dataset, tree in multiview_trees(r):
            for split in splits:
                split_dir = os.path.join(tree, split)
                if not os.path.isdir(split_dir):
                    report.missing_splits.append(split_dir)
                    continue
                report.trees.append(f"{dataset}/{split}: {split_dir}")
                samples.extend(_scan_split(dataset, split, split_dir, report))
    _refuse_duplicate_names(samples)
    if not report.trees:
        raise DataError(f"none of the split folders exist: {', '.join(report.missing_splits)}")
    if report.missing_splits:
        warnings.warn(f"split folder(s) not found, skipped: {', '.join(report.missing_splits)}",
                      IncompleteSceneWarning, stacklevel=2)
    if report.incomplete_scenes:
        if strict:
            raise DataError(report.summary())
        warnings.warn(report.summary(), IncompleteSceneWarning, stacklevel=2)
    if not samples:
        raise DataError(f"no complete 4-view sample found under {root}\n{report.summary()}")
    return SampleList(samples, report)


# --------------------------------------------------------------------------- evaluation sets
# The benchmark trees' layouts; the datasets that use them are listed in data/datasets.py.
_EVAL_LAYOUT = {
    # layout -> (tree folder name, image folders (left, right), GT folders by key)
    "kitti2015": ("data_scene_flow", ("image_2", "image_3"), {
        "flow_occ": "flow_occ", "flow_noc": "flow_noc",
        "disp_occ_0": "disp_occ_0", "disp_noc_0": "disp_noc_0",
        "disp_occ_1": "disp_occ_1", "disp_noc_1": "disp_noc_1", "obj_map": "obj_map"}),
    "kitti2012": ("data_stereo_flow", ("colored_0", "colored_1"), {
        "flow_occ": "flow_occ", "flow_noc": "flow_noc",
        "disp_occ_0": "disp_occ", "disp_noc_0": "disp_noc"}),
}

GT_KEYS = ("flow_gt", "flow_valid_occ", "flow_valid_noc", "disp_gt", "disp_valid_occ", "disp_valid_noc",
           "disp1_gt", "disp1_valid_occ", "disp1_valid_noc", "fg_mask")


def _read_obj_map(path: str) -> np.ndarray:
    img = io._imread_png(path, "object map")
    if img.ndim == 3:  # some copies are saved as RGB; every channel carries the index
        img = img.max(axis=2)
    return img


@dataclass
class EvalSample:
    """One benchmark scene (frames 10/11).  ``paths`` maps file keys to paths (None = absent)."""

    name: str
    dataset: str
    split: str
    paths: Dict[str, Optional[str]]

    def load(self) -> Dict[str, Optional[np.ndarray]]:
        """Read the files.

        Returns a dict with ``image_1``, ``image_2``, ``image_3``,
        ``image_4`` (uint8 [H, W, 3]), ``flow_gt`` [H, W, 2] float32 (10 -> 11, left),
        ``flow_valid_occ``/``flow_valid_noc`` [H, W] bool, ``disp_gt`` [H, W] float32 (frame 10),
        ``disp_valid_occ``/``disp_valid_noc``, ``disp1_gt``/``disp1_valid_occ``/``disp1_valid_noc``
        (frame-11 disparity in frame 10's reference; 2015 only) and ``fg_mask`` [H, W] bool
        (obj_map > 0; 2015 only).  Keys that the dataset or split lacks are None.
        """
        p = self.paths
        out: Dict[str, Optional[np.ndarray]] = {k: None for k in IMAGE_KEYS + GT_KEYS}
        for k in IMAGE_KEYS:
            if p.get(k):
                out[k] = io.read_image(p[k])
        if p.get("flow_occ"):
            out["flow_gt"], out["flow_valid_occ"] = io.read_flow_png(p["flow_occ"])
            out["flow_valid_noc"] = io.read_flow_png(p["flow_noc"])[1]
        if p.get("disp_occ_0"):
            out["disp_gt"], out["disp_valid_occ"] = io.read_disp_png(p["disp_occ_0"])
            out["disp_valid_noc"] = io.read_disp_png(p["disp_noc_0"])[1]
        if p.get("disp_occ_1"):
            out["disp1_gt"], out["disp1_valid_occ"] = io.read_disp_png(p["disp_occ_1"])
            out["disp1_valid_noc"] = io.read_disp_png(p["disp_noc_1"])[1]
        if p.get("obj_map"):
            out["fg_mask"] = _read_obj_map(p["obj_map"]) > 0
        shape = out["image_1"].shape[:2]
        for k, v in out.items():
            if v is not None and v.shape[:2] != shape:
                raise DataError(f"{self.dataset} scene {self.name}: {k} is {v.shape[1]}x{v.shape[0]} "
                                f"but image_1 is {shape[1]}x{shape[0]} ({p.get(k) or p})")
        return out


def eval_tree(root: str, layout: str, split: str = "training", dataset: Optional[str] = None) -> str:
    """The benchmark split folder of a tree in ``layout`` under ``root`` (see the module docstring)."""
    dataset = dataset or layout
    if layout not in _EVAL_LAYOUT:
        raise DataError(f"unknown benchmark layout {layout!r} (known: {', '.join(_EVAL_LAYOUT)})")
    if not os.path.isdir(root):
        raise DataError(f"dataset root not found: {root}")
    tree_name = _EVAL_LAYOUT[layout][0]
    candidates = [os.path.join(root, tree_name, split), os.path.join(root, split)]
    for c in candidates:
        if os.path.isdir(c):
            return c
    raise DataError(f"no {dataset} {split} folder under {root}: looked for " + " and ".join(candidates))


def find_benchmark_samples(root: str, split: str, layout: str, dataset: Optional[str] = None
                           ) -> List[EvalSample]:
    """The scenes (frames 10/11) of ``split`` of a benchmark tree in ``layout`` ("kitti2015",
    "kitti2012"); "training" with the ground-truth paths, "testing" images only.

    ``dataset`` (default ``layout``) names the samples and the messages: the synthetic world
    is a tree in the KITTI 2015 layout.  A missing folder or file is a DataError; the
    registry of datasets (``data/datasets.py``) calls this.
    """
    root, dataset = str(root), dataset or layout
    with_gt = split == "training"
    folder = eval_tree(root, layout, split, dataset)
    _, (left, right), gt = _EVAL_LAYOUT[layout]
    left_dir = os.path.join(folder, left)
    if not os.path.isdir(left_dir):
        raise DataError(f"{dataset}: left image folder {left}/ missing in {folder}")
    folders = dict(gt) if with_gt else {}
    for key, sub in folders.items():
        if not os.path.isdir(os.path.join(folder, sub)):
            raise DataError(f"{dataset}: ground-truth folder {sub}/ missing in {folder}")
    scenes = sorted(m.group(1) for m in map(_FRAME_RE.match, os.listdir(left_dir))
                    if m and m.group(2) == "10")
    if not scenes:
        raise DataError(f"{dataset}: no SSSSSS_10.png frames in {left_dir}")
    samples = []
    for scene in scenes:
        paths: Dict[str, Optional[str]] = {}
        for key, sub, frame in (("image_1", left, 10), ("image_2", right, 10),
                                ("image_3", left, 11), ("image_4", right, 11)):
            path = os.path.join(folder, sub, f"{scene}_{frame}.png")
            paths[key] = path if os.path.isfile(path) else None
        for key, sub in folders.items():
            path = os.path.join(folder, sub, f"{scene}_10.png")
            if not os.path.isfile(path):
                raise DataError(f"{dataset}: ground-truth file {sub}/{scene}_10.png missing in {folder}")
            paths[key] = path
        for path in filter(None, paths.values()):  # a truncated PNG fails here, not mid-evaluation
            io._check_png_file(path, f"{dataset} image or ground truth")
        samples.append(EvalSample(scene, dataset, split, paths))
    return samples
