"""The registry of evaluation datasets: each name, how to find its scenes, and what it has.

One entry per dataset (:data:`DATASETS`); everything that lists or dispatches on dataset
names - ``flow2stereo eval`` / ``submit`` (their ``--dataset`` choices), the evaluation's
size policy, the submission writer, the baselines - reads it.  Adding a dataset is one
:class:`Dataset` entry::

    Dataset("name", find=<(root, split) -> [EvalSample]>, has_ground_truth=True/False,
            eval_size=(H, W) or (0, 0), submission=SubmissionLayout(...) or None, help="...")

``find(root, split)`` lists the scenes of ``split`` ("training": the scored set, with its
ground-truth paths; "testing": images only) as :class:`~flow2stereo_tf.data.kitti.EvalSample`
objects, raising DataError for missing folders or files.  A dataset without ground truth can
be predicted and submitted but not scored.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from typing import Callable, Dict, List, Optional, Tuple

from flow2stereo_tf.data.kitti import EvalSample, find_benchmark_samples
from flow2stereo_tf.errors import DataError

Finder = Callable[[str, str], List[EvalSample]]


@dataclass(frozen=True)
class SubmissionLayout:
    """Where a benchmark wants the results of a test scene (devkit readmes, evaluation/submission.py).

    flow_folder, disparity_folder: the folders of the flow and disparity PNGs;
    zip_keeps_folder: whether the zip's paths keep that folder (KITTI 2015) or are flat (2012).
    """

    flow_folder: str
    disparity_folder: str
    zip_keeps_folder: bool


@dataclass(frozen=True)
class Dataset:
    """One evaluation dataset.

    Attributes:
      name: the ``--dataset`` value.
      find: ``(root, split) -> [EvalSample]`` (see the module docstring).
      has_ground_truth: whether ``find(root, "training")`` carries ground truth to score.
      eval_size: the inference (H, W) when neither the command line nor ``[eval]`` sets one;
        (0, 0) = each image's own size rounded up to a multiple of 64.
      submission: the benchmark's test-set layout, or None (no submissions).
      help: one line for ``--help``.
    """

    name: str
    find: Finder
    has_ground_truth: bool
    eval_size: Tuple[int, int]
    submission: Optional[SubmissionLayout]
    help: str


_KITTI_2015_SUBMISSION = SubmissionLayout("flow", "disp_0", True)

DATASETS: Dict[str, Dataset] = {d.name: d for d in (
    Dataset("kitti2015", partial(find_benchmark_samples, layout="kitti2015", dataset="kitti2015"),
            True, (384, 1280), _KITTI_2015_SUBMISSION, "KITTI 2015 scene flow (data_scene_flow/)"),
    Dataset("kitti2012", partial(find_benchmark_samples, layout="kitti2012", dataset="kitti2012"),
            True, (384, 1280), SubmissionLayout("flow", "disp", False),
            "KITTI 2012 stereo / flow (data_stereo_flow/)"),
    # make-synthetic's world, written in the KITTI 2015 layout; scored at its own size.
    Dataset("synthetic", partial(find_benchmark_samples, layout="kitti2015", dataset="synthetic"),
            True, (0, 0), _KITTI_2015_SUBMISSION,
            "the synthetic world of make-synthetic (KITTI 2015 layout)"),
)}


def dataset_names(ground_truth: Optional[bool] = None, submission: Optional[bool] = None
                  ) -> Tuple[str, ...]:
    """The registered names, optionally only those with (or without) ground truth or a
    submission layout; the ``--dataset`` choices of the commands."""
    return tuple(name for name, d in DATASETS.items()
                 if (ground_truth is None or d.has_ground_truth == ground_truth)
                 and (submission is None or (d.submission is not None) == submission))


def get_dataset(name: str) -> Dataset:
    """The entry of ``name``; DataError naming the known datasets otherwise."""
    if name not in DATASETS:
        raise DataError(f"unknown dataset {name!r} (known: {', '.join(DATASETS)})")
    return DATASETS[name]


def eval_samples(root: str, name: str) -> List[EvalSample]:
    """The scored set: every scene of the ``training`` split with its ground truth.

    A missing folder or ground-truth file is a DataError, and so is a dataset without
    ground truth.
    """
    entry = get_dataset(name)
    if not entry.has_ground_truth:
        raise DataError(f"dataset {name!r} has no ground truth to evaluate against")
    return entry.find(str(root), "training")


def test_samples(root: str, name: str) -> List[EvalSample]:
    """The benchmark test pairs (``testing`` split, images only) for submissions."""
    return get_dataset(name).find(str(root), "testing")


test_samples.__test__ = False  # not a pytest test, despite its name
