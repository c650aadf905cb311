"""Which sample finder reads ``[data] root``: the one place that looks at ``[data] dataset``."""
from __future__ import annotations

from flow2stereo_tf.config import DataConfig
from flow2stereo_tf.data.kitti import SampleList, find_multiview_samples
from flow2stereo_tf.data.stereo_folders import find_folder_samples
from flow2stereo_tf.errors import ConfigError


def find_training_samples(data: DataConfig) -> SampleList:
    """The 4-view training samples of ``data.root`` in the layout ``data.dataset`` names.

    "kitti" and "synthetic" (make-synthetic's KITTI 2015 layout) are the multi-view trees of
    ``data/kitti.py``, filtered by ``data.splits``; "folders" is left/ and right/ frames
    (``data/stereo_folders.py``), which has no splits.
    """
    if not data.root:
        raise ConfigError("[data] root is empty: set it to the dataset folder "
                          "(e.g. --set data.root=/data/kitti)")
    if data.dataset == "folders":
        return find_folder_samples(data.root)
    if data.dataset in ("kitti", "synthetic"):
        return find_multiview_samples(data.root, data.splits)
    raise ConfigError(f"[data] dataset = {data.dataset!r} has no training samples")
