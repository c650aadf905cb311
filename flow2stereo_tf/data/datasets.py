"""The registry of datasets: each name, how to find its training samples or its evaluation
scenes, and what it has.

One entry per dataset (:data:`DATASETS`); everything that lists or dispatches on dataset
names reads it: training (``[data] dataset``: :func:`find_training_samples`), ``flow2stereo
eval`` / ``submit`` (their ``--dataset`` choices), the evaluation's size policy, the
submission writer, the baselines.  Adding a dataset is one :class:`Dataset` entry::

    Dataset("name", find=<(root, split) -> [EvalSample]> or None, has_ground_truth=True/False,
            eval_size=(H, W) or (0, 0), submission=SubmissionLayout(...) or None, help="...",
            training=<(root, splits) -> SampleList> or None)

``find(root, split)`` lists the scenes of ``split`` ("training": the scored set, with its
ground-truth paths; "testing": images only) as :class:`~flow2stereo_tf.data.kitti.EvalSample`
objects, raising DataError for missing folders or files.  A dataset without ground truth can
be predicted and submitted but not scored.  ``training(root, splits)`` lists the 4-view
training samples (:class:`~flow2stereo_tf.data.kitti.FourViewSample`) of ``splits``.
``synthetic`` is both: make-synthetic's world, trained on through its multi-view tree and
scored on its KITTI 2015 tree.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from typing import Callable, Dict, List, Optional, Sequence, Tuple, Union

from flow2stereo_tf.config import DataConfig
from flow2stereo_tf.data.kitti import (
    EvalSample,
    SampleList,
    find_benchmark_samples,
    find_multiview_samples,
)
from flow2stereo_tf.data.stereo_folders import find_folder_samples
from flow2stereo_tf.errors import ConfigError, DataError

Finder = Callable[[str, str], List[EvalSample]]
TrainingFinder = Callable[[str, Union[str, Sequence[str]]], SampleList]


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
      name: the ``--dataset`` value (and the ``[data] dataset`` one, for training).
      find: ``(root, split) -> [EvalSample]`` (see the module docstring); None: not evaluated.
      has_ground_truth: whether ``find(root, "training")`` carries ground truth to score.
      eval_size: the inference (H, W) when neither the command line nor ``[eval]`` sets one;
        (0, 0) = each image's own size rounded up to a multiple of 64.
      submission: the benchmark's test-set layout, or None (no submissions).
      help: one line for ``--help``.
      training: ``(root, splits) -> SampleList`` of 4-view training samples; None: not
        trained on.
    """

    name: str
    find: Optional[Finder]
    has_ground_truth: bool
    eval_size: Tuple[int, int]
    submission: Optional[SubmissionLayout]
    help: str
    training: Optional[TrainingFinder] = None


_KITTI_2015_SUBMISSION = SubmissionLayout("flow", "disp_0", True)

DATASETS: Dict[str, Dataset] = {d.name: d for d in (
    Dataset("kitti2015", partial(find_benchmark_samples, layout="kitti2015", dataset="kitti2015"),
            True, (384, 1280), _KITTI_2015_SUBMISSION, "KITTI 2015 scene flow (data_scene_flow/)"),
    Dataset("kitti2012", partial(find_benchmark_samples, layout="kitti2012", dataset="kitti2012"),
            True, (384, 1280), SubmissionLayout("flow", "disp", False),
            "KITTI 2012 stereo / flow (data_stereo_flow/)"),
    # make-synthetic's world: trained on through its multi-view tree, scored at its own size
    # on its KITTI 2015 tree.
    Dataset("synthetic", partial(find_benchmark_samples, layout="kitti2015", dataset="synthetic"),
            True, (0, 0), _KITTI_2015_SUBMISSION,
            "the synthetic world of make-synthetic (KITTI 2015 layout)",
            training=find_multiview_samples),
    Dataset("kitti", None, False, (0, 0), None,
            "the KITTI multi-view extensions (data_scene_flow_multiview/, data_stereo_flow_multiview/)",
            training=find_multiview_samples),
    Dataset("folders", None, False, (0, 0), None, "left/ and right/ frames of stereo videos",
            training=lambda root, splits: find_folder_samples(root)),  # no splits
)}


def dataset_names(ground_truth: Optional[bool] = None, submission: Optional[bool] = None,
                  training: Optional[bool] = None, evaluation: Optional[bool] = None
                  ) -> Tuple[str, ...]:
    """The registered names, optionally only those that are (or are not) trained on, or
    evaluated (``ground_truth`` and ``submission`` filter the evaluated ones by whether they
    have ground truth or a submission layout); the ``--dataset`` choices of the commands."""
    evaluation = True if ground_truth is not None or submission is not None else evaluation
    return tuple(name for name, d in DATASETS.items()
                 if (evaluation is None or (d.find is not None) == evaluation)
                 and (training is None or (d.training is not None) == training)
                 and (ground_truth is None or d.has_ground_truth == ground_truth)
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
    find = _finder(entry)
    if not entry.has_ground_truth:
        raise DataError(f"dataset {name!r} has no ground truth to evaluate against")
    return find(str(root), "training")


def test_samples(root: str, name: str) -> List[EvalSample]:
    """The benchmark test pairs (``testing`` split, images only) for submissions."""
    return _finder(get_dataset(name))(str(root), "testing")


def _finder(entry: Dataset) -> Finder:
    if entry.find is None:
        raise DataError(f"dataset {entry.name!r} is trained on, not evaluated (evaluated: "
                        f"{', '.join(dataset_names(evaluation=True))})")
    return entry.find


def training_samples(name: str, root, splits: Union[str, Sequence[str]] = ("training",)) -> SampleList:
    """The 4-view training samples of ``root`` (a folder, or several) in the layout of dataset
    ``name``, filtered by ``splits`` where the layout has splits."""
    trained_on = dataset_names(training=True)
    if name not in DATASETS:
        raise ConfigError(f"[data] dataset = {name!r} is not one of {sorted(trained_on)}")
    entry = DATASETS[name]
    if entry.training is None:
        raise ConfigError(f"dataset {name!r} has no training samples (trained on: "
                          f"{', '.join(trained_on)})")
    return entry.training(root, splits)


def find_training_samples(data: DataConfig) -> SampleList:
    """The training samples ``[data]`` names: ``dataset``'s samples of ``root`` and ``splits``."""
    if not data.root:
        raise ConfigError("[data] root is empty: set it to the dataset folder "
                          "(e.g. --set data.root=/data/kitti)")
    return training_samples(data.dataset, data.root, data.splits)


test_samples.__test__ = False  # not a pytest test, despite its name
