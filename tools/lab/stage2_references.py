"""Fill references for stage 2: a teacher's confident flow, extended without learning anything.

Stage 2 supervises a student with the teacher's confident predictions (paper Sec. 4.2).  What
the student gains on the pixels the teacher is not confident about is measured against a
reference that learns nothing: keep the teacher's flow where its forward-backward check passes
and fill every other pixel from the confident ones, either with the value of the nearest
confident pixel (:func:`nearest_fill`) or with OpenCV's Navier-Stokes inpainting (:func:`inpaint_fill`).
Applied to the ground truth's non-occluded flow instead of a teacher's, the same fill shows how
much of the occluded error the visible motion alone explains.
"""
from __future__ import annotations

from typing import Callable

import cv2
import numpy as np

from flow2stereo_tf.errors import ShapeError
from flow2stereo_tf.ops.occlusion import occlusion
from flow2stereo_tf.serving.predict import predict_flow

FILL_METHODS = ("nearest", "inpaint")
FlowFn = Callable[[np.ndarray, np.ndarray], np.ndarray]


def _check(values: np.ndarray, known: np.ndarray) -> None:
    if values.ndim != 3 or known.shape != values.shape[:2]:
        raise ShapeError(f"values must be [H, W, C] and known [H, W]; got {values.shape} and "
                         f"{known.shape}")


def nearest_fill(values: np.ndarray, known: np.ndarray) -> np.ndarray:
    """Each unknown pixel takes the value of its nearest known pixel (Euclidean, OpenCV's 5x5
    distance mask: exact up to about 2 % of the distance).

    values [H, W, C], known [H, W] bool -> [H, W, C] float32 (values unchanged where known;
    all zeros when nothing is known).
    """
    _check(values, known)
    known = np.asarray(known, bool)
    out = np.asarray(values, np.float32).copy()
    if known.all() or not known.any():
        return out if known.any() else np.zeros_like(out)
    # Labels name the nearest zero pixel of the source, so the known pixels are the zeros.
    _, labels = cv2.distanceTransformWithLabels((~known).astype(np.uint8), cv2.DIST_L2, 5,
                                                labelType=cv2.DIST_LABEL_PIXEL)
    flat_known = np.flatnonzero(known.ravel())
    lut = np.zeros(labels.max() + 1, np.int64)
    lut[labels.ravel()[flat_known]] = flat_known
    source = lut[labels.ravel()]
    return out.reshape(-1, out.shape[-1])[source].reshape(out.shape)


def inpaint_fill(values: np.ndarray, known: np.ndarray, radius: float = 5.0) -> np.ndarray:
    """Unknown pixels inpainted channel by channel with OpenCV's Navier-Stokes method (float32).

    Not Telea's method: on float32 input OpenCV 5.1's Telea fills even a constant field with
    values far from it (seen with a 9x11 field), Navier-Stokes keeps it constant.

    values [H, W, C], known [H, W] bool -> [H, W, C] float32 (values unchanged where known).
    """
    _check(values, known)
    known = np.asarray(known, bool)
    out = np.asarray(values, np.float32).copy()
    if known.all() or not known.any():
        return out if known.any() else np.zeros_like(out)
    hole = (~known).astype(np.uint8)
    for c in range(out.shape[-1]):
        out[..., c] = cv2.inpaint(np.ascontiguousarray(out[..., c]), hole, radius, cv2.INPAINT_NS)
    out[known] = np.asarray(values, np.float32)[known]
    return out


def check_method(method: str) -> str:
    """``method`` if it is one of FILL_METHODS, else ValueError."""
    if method not in FILL_METHODS:
        raise ValueError(f"fill method must be one of {FILL_METHODS}, got {method!r}")
    return method


def fill(values: np.ndarray, known: np.ndarray, method: str = "nearest") -> np.ndarray:
    """:func:`nearest_fill` or :func:`inpaint_fill` by name."""
    check_method(method)
    return nearest_fill(values, known) if method == "nearest" else inpaint_fill(values, known)


def confident_flow(model, image1: np.ndarray, image2: np.ndarray, config_eval,
                   alpha1: float = 0.01, alpha2: float = 0.5):
    """(flow [H, W, 2], confident [H, W] bool): the model's flow image1 -> image2 at the
    evaluation protocol's size, and where it passes the forward-backward check against the
    flow image2 -> image1 (``ops.occlusion``, the stage-1 tolerances)."""
    def run(a, b):
        return predict_flow(model, a, b, height=config_eval.height, width=config_eval.width,
                            resize_method=config_eval.resize_method)
    fw, bw = run(image1, image2), run(image2, image1)
    occ_fw, _ = occlusion(fw[None], bw[None], alpha1, alpha2)
    return fw, np.asarray(occ_fw)[0, ..., 0] < 0.5


def filled_teacher_predictor(model, config_eval, method: str = "nearest", alpha1: float = 0.01,
                             alpha2: float = 0.5) -> FlowFn:
    """``(image1, image2) -> flow``: the teacher's confident flow, the rest filled by ``method``.

    For ``evaluation.loop.evaluate_predictor`` (flow and stereo alike: a stereo pair is the
    flow left -> right).
    """
    check_method(method)  # a wrong name fails here, not at the first pair

    def predict(image1, image2):
        flow, confident = confident_flow(model, image1, image2, config_eval, alpha1, alpha2)
        return fill(flow, confident, method)
    return predict
