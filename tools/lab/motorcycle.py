"""Evaluation samples built from arrays, and real data with real ground truth.

:func:`motorcycle_sample` (also importable from :mod:`flow2stereo_tf.evaluation.metrics`)
turns scikit-image's Middlebury 2014 Motorcycle pair into an EvalSample for
both disparity and left -> right flow.
"""
from __future__ import annotations

import numpy as np

from flow2stereo_tf.errors import DataError


class ArraySample:
    """An EvalSample built from arrays (``.name``, ``.load()`` -> the loader's dict)."""

    def __init__(self, name: str, arrays: dict):
        self.name = name
        self._arrays = arrays

    def load(self) -> dict:
        return dict(self._arrays)


def motorcycle_sample() -> ArraySample:
    """Middlebury 2014 Motorcycle (skimage, x4 down-sampled, 500x741) as a sample.

    Stereo: disp_gt = d (left[y,x] <-> right[y,x-d]), valid where finite.
    Flow: the pair left -> right (image_3 = right) with gt (u, v) = (-d, 0).
    noc = valid and x - d >= 0 (the match stays inside the right image); the
    file has no true occlusion map, so ``occ`` only holds out-of-frame pixels.
    Raises DataError if scikit-image is missing.
    """
    try:
        from skimage import data as skdata
    except ImportError:
        raise DataError("motorcycle_sample needs scikit-image (pip install scikit-image)") from None
    left, right, disp = skdata.stereo_motorcycle()
    disp = np.asarray(disp, np.float32)
    valid = np.isfinite(disp)
    d = np.where(valid, disp, 0.0).astype(np.float32)
    xs = np.arange(d.shape[1], dtype=np.float32)[None, :]
    noc = valid & (xs - d >= 0)
    flow = np.stack([-d, np.zeros_like(d)], -1)
    arrays = {"image_1": left, "image_2": right, "image_3": right,
              "image_4": None, "flow_gt": flow, "flow_valid_occ": valid,
              "flow_valid_noc": noc, "disp_gt": d, "disp_valid_occ": valid,
              "disp_valid_noc": noc, "fg_mask": None}
    return ArraySample("motorcycle", arrays)
