"""Classical baselines as ``fn(image1, image2) -> flow [H,W,2]`` predictors.

They plug into :func:`flow2stereo_tf.evaluation.loop.evaluate_predictor`, so every
table can show what a user gets without learning:

* :func:`zero_flow_predictor` - flow 0 everywhere (and so disparity 0);
* :func:`opencv_flow_predictor` - OpenCV DIS optical flow (preset medium);
* :func:`opencv_stereo_predictor` - OpenCV StereoSGBM (3-way), returned as the
  left -> right map (u = -d, v = 0); pixels SGBM leaves without a match are
  filled like the KITTI devkit's ``interpolateBackground`` so the numbers are
  over all ground-truth pixels, as the benchmark scores a sparse method.
"""
from __future__ import annotations

from typing import Callable

import numpy as np

from flow2stereo_tf.errors import ConfigError, ShapeError
from flow2stereo_tf.evaluation.loop import evaluate_predictor

FlowFn = Callable[[np.ndarray, np.ndarray], np.ndarray]


def _to_gray_u8(image) -> np.ndarray:
    """uint8 or float-in-[0,1] image [H,W,3] or [H,W] -> uint8 gray [H,W]."""
    import cv2
    img = np.asarray(image)
    if img.dtype != np.uint8:
        img = np.clip(np.round(img.astype(np.float64) * 255.0), 0, 255).astype(np.uint8)
    if img.ndim == 3 and img.shape[-1] == 3:
        return cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    if img.ndim == 2:
        return img
    raise ShapeError(f"image must be [H,W,3] or [H,W], got {img.shape}")


def _check_pair(a: np.ndarray, b: np.ndarray) -> None:
    if a.shape != b.shape:
        raise ShapeError(f"image1 {a.shape} and image2 {b.shape} differ in size")


def zero_flow_predictor() -> FlowFn:
    """fn(image1, image2) -> zeros [H,W,2] float32."""
    def predict(image1, image2):
        a = np.asarray(image1)
        _check_pair(a, np.asarray(image2))
        return np.zeros(a.shape[:2] + (2,), np.float32)
    return predict


def opencv_flow_predictor(preset: str = "medium") -> FlowFn:
    """OpenCV DIS optical flow on gray images: fn(image1, image2) -> flow [H,W,2] float32."""
    import cv2
    presets = {"ultrafast": cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST,
               "fast": cv2.DISOPTICAL_FLOW_PRESET_FAST,
               "medium": cv2.DISOPTICAL_FLOW_PRESET_MEDIUM}
    if preset not in presets:
        raise ConfigError(f"preset must be one of {sorted(presets)}, got {preset!r}")
    dis = cv2.DISOpticalFlow_create(presets[preset])

    def predict(image1, image2):
        a, b = _to_gray_u8(image1), _to_gray_u8(image2)
        _check_pair(a, b)
        return dis.calc(a, b, None).astype(np.float32)
    return predict


def sgbm_disparity(left, right, num_disparities: int = 128, block_size: int = 5):
    """StereoSGBM (MODE_SGBM_3WAY) on RGB: -> (disparity [H,W] float32, valid [H,W] bool).

    P1 = 8*3*b^2, P2 = 32*3*b^2, uniqueness 5, speckle window 100 / range 2.
    num_disparities is rounded down to a multiple of 16 and capped at W/2 so
    small images still work.
    """
    import cv2
    l, r = np.asarray(left), np.asarray(right)
    _check_pair(l, r)
    if l.dtype != np.uint8:
        l = np.clip(np.round(l * 255.0), 0, 255).astype(np.uint8)
        r = np.clip(np.round(np.asarray(r) * 255.0), 0, 255).astype(np.uint8)
    width = l.shape[1]
    nd = max(16, min(int(num_disparities), width // 2) // 16 * 16)
    channels = 3 if l.ndim == 3 else 1
    sgbm = cv2.StereoSGBM_create(
        minDisparity=0, numDisparities=nd, blockSize=block_size,
        P1=8 * channels * block_size ** 2, P2=32 * channels * block_size ** 2,
        uniquenessRatio=5, speckleWindowSize=100, speckleRange=2,
        mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY)
    raw = sgbm.compute(l, r)  # int16, disparity * 16; no match -> -16
    valid = raw >= 0
    return raw.astype(np.float32) / 16.0, valid


def interpolate_background(values, valid) -> np.ndarray:
    """The KITTI devkit's ``interpolateBackground`` for [H,W] or [H,W,C] values.

    Per row, each gap between valid pixels takes the per-channel minimum of its
    two valid neighbours, and the row ends copy the nearest valid value; then
    all-invalid rows at the top / bottom copy the nearest filled row.  Rows
    still without a value (all-invalid rows inside the image) are set to 0.
    """
    x = np.asarray(values, np.float32)
    v = np.asarray(valid, bool)
    squeeze = x.ndim == 2
    if squeeze:
        x = x[..., None]
    h, w = v.shape
    idx = np.arange(w)[None, :].repeat(h, 0)
    prev = np.maximum.accumulate(np.where(v, idx, -1), axis=1)
    nxt = np.minimum.accumulate(np.where(v, idx, w)[:, ::-1], axis=1)[:, ::-1]
    rows = np.arange(h)[:, None]
    xp = x[rows, np.clip(prev, 0, w - 1)]
    xn = x[rows, np.clip(nxt, 0, w - 1)]
    has_p, has_n = (prev >= 0)[..., None], (nxt < w)[..., None]
    filled = np.where(has_p & has_n, np.minimum(xp, xn), np.where(has_p, xp, xn))
    out = np.where(v[..., None], x, filled)
    row_ok = v.any(axis=1)
    if row_ok.any():
        first, last = np.argmax(row_ok), h - 1 - np.argmax(row_ok[::-1])
        out[:first] = out[first]
        out[last + 1:] = out[last]
        inner_bad = ~row_ok
        inner_bad[:first] = inner_bad[last + 1:] = False
        out[inner_bad] = 0.0
    else:
        out[:] = 0.0
    return out[..., 0] if squeeze else out


def opencv_stereo_predictor(num_disparities: int = 128, block_size: int = 5,
                            fill: bool = True) -> FlowFn:
    """StereoSGBM as a left -> right flow predictor: fn(left, right) -> [H,W,2] = (-d, 0).

    fill=True fills unmatched pixels with :func:`interpolate_background`
    (KITTI's rule for sparse submissions); fill=False leaves them at d = 0.
    """
    def predict(left, right):
        disp, valid = sgbm_disparity(left, right, num_disparities, block_size)
        disp = interpolate_background(disp, valid) if fill else np.where(valid, disp, 0.0)
        return np.stack([-disp, np.zeros_like(disp)], -1).astype(np.float32)
    return predict


def baseline_results(samples, config_eval=None, dataset: str = "", progress: bool = True,
                     num_disparities: int = 128) -> dict:
    """Evaluate the zero-flow and OpenCV (DIS-medium flow, SGBM stereo) baselines.

    Returns {"zero_flow": result, "opencv": result} in the evaluation JSON schema.
    """
    samples = list(samples)
    zero = evaluate_predictor(zero_flow_predictor(), samples, config_eval, dataset=dataset,
                              progress=progress, label="zero flow")
    opencv = evaluate_predictor(opencv_flow_predictor("medium"), samples, config_eval,
                                stereo_fn=opencv_stereo_predictor(num_disparities),
                                dataset=dataset, progress=progress,
                                label=f"OpenCV DIS-medium / SGBM-3way ({num_disparities} disp)")
    return {"zero_flow": zero, "opencv": opencv}
