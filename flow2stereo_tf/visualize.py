"""Colour codings for flow, disparity and their errors.

* :func:`flow_to_color` - the Middlebury colour wheel of Baker et al. (ICCV 2007 /
  IJCV 2011; Scharstein's ``colorcode.cpp``): 55 hues RY15 YG6 GC4 CB11 BM13 MR6,
  saturation by |w| / max_flow, vectors beyond max_flow darkened to 75 %.
* :func:`flow_to_color_tf1` - the original DDFlow/SelFlow test code's
  UnFlow-style HSV coding (also the KITTI devkit's ``writeFalseColors``):
  hue = angle, saturation = 8 |w| / max_flow clipped to 1, value 1.
* :func:`disparity_to_color` - the KITTI devkit's disparity false colours.
* :func:`flow_error_image`, :func:`disparity_error_image` - the KITTI devkit's
  ``errorImage`` (log colours: blue = small, red = large error relative to
  3 px / 5 %; pixels outside ``noc`` at half brightness; 3x3 dilation), the
  style of the paper's Fig. 4 and Fig. 5.

All functions return uint8 RGB [H,W,3] unless stated; ``data.io.write_image`` saves them (this
module only colours: it writes no files).
"""
from __future__ import annotations

from typing import Optional

import numpy as np

from flow2stereo_tf.errors import ShapeError

__all__ = ["KITTI_LOG_COLORS", "make_colorwheel", "flow_to_color", "flow_to_color_tf1",
           "disparity_to_color", "flow_error_image", "disparity_error_image"]

# Baker et al. wheel: (number of colours, start RGB, end RGB) per segment.
_WHEEL_SEGMENTS = (
    ("RY", 15, (255, 0, 0), (255, 255, 0)),
    ("YG", 6, (255, 255, 0), (0, 255, 0)),
    ("GC", 4, (0, 255, 0), (0, 255, 255)),
    ("CB", 11, (0, 255, 255), (0, 0, 255)),
    ("BM", 13, (0, 0, 255), (255, 0, 255)),
    ("MR", 6, (255, 0, 255), (255, 0, 0)),
)

# KITTI devkit log_colormap.h: [lower, upper) of the normalised error, RGB.
KITTI_LOG_COLORS = np.array([
    [0.0, 0.0625, 49, 54, 149],
    [0.0625, 0.125, 69, 117, 180],
    [0.125, 0.25, 116, 173, 209],
    [0.25, 0.5, 171, 217, 233],
    [0.5, 1.0, 224, 243, 248],
    [1.0, 2.0, 254, 224, 144],
    [2.0, 4.0, 253, 174, 97],
    [4.0, 8.0, 244, 109, 67],
    [8.0, 16.0, 215, 48, 39],
    [16.0, np.inf, 165, 0, 38],
], np.float64)

# KITTI devkit io_disp.h writeFalseColors: RGB anchor and its bin weight.
_DISP_MAP = np.array([[0, 0, 0, 114], [0, 0, 1, 185], [1, 0, 0, 114], [1, 0, 1, 174],
                      [0, 1, 0, 114], [0, 1, 1, 185], [1, 1, 0, 114], [1, 1, 1, 0]], np.float64)


def make_colorwheel() -> np.ndarray:
    """The 55-colour Baker et al. wheel, uint8 [55,3] RGB, starting at red.

    Within a segment of n colours, colour i moves from the start towards the
    end colour by floor(255 * i / n) (integer division as in colorcode.cpp).
    """
    rows = []
    for _, n, start, end in _WHEEL_SEGMENTS:
        step = (255 * np.arange(n)) // n
        for i in range(n):
            rows.append([s + (step[i] if e > s else -step[i] if e < s else 0)
                         for s, e in zip(start, end)])
    return np.asarray(rows, np.uint8)


def _as_flow(flow) -> np.ndarray:
    flow = np.asarray(flow, np.float64)
    if flow.ndim != 3 or flow.shape[-1] != 2:
        raise ShapeError(f"flow must have shape [H,W,2], got {flow.shape}")
    return flow


def flow_to_color(flow, max_flow: Optional[float] = None, valid=None) -> np.ndarray:
    """Middlebury colour coding: flow [H,W,2] (u right, v down) -> uint8 RGB [H,W,3].

    max_flow: the radius that maps to full saturation (default: the largest
    valid |w|).  Unknown vectors (non-finite or |u|,|v| > 1e9) and pixels where
    ``valid`` [H,W] is False are black.
    """
    flow = _as_flow(flow)
    u, v = flow[..., 0], flow[..., 1]
    known = np.isfinite(u) & np.isfinite(v) & (np.abs(u) <= 1e9) & (np.abs(v) <= 1e9)
    if valid is not None:
        known &= np.asarray(valid) > 0
    u = np.where(known, u, 0.0)
    v = np.where(known, v, 0.0)
    rad = np.hypot(u, v)
    if max_flow is None:
        max_flow = float(rad[known].max()) if known.any() else 0.0
    scale = max(float(max_flow), np.finfo(np.float64).eps)
    u, v, rad = u / scale, v / scale, rad / scale
    wheel = make_colorwheel().astype(np.float64) / 255.0
    n = wheel.shape[0]
    fk = (np.arctan2(-v, -u) / np.pi + 1.0) / 2.0 * (n - 1)
    k0 = np.floor(fk).astype(np.int64)
    k1 = (k0 + 1) % n
    f = (fk - k0)[..., None]
    col = (1 - f) * wheel[k0] + f * wheel[k1]
    r = rad[..., None]
    col = np.where(r <= 1, 1 - r * (1 - col), col * 0.75)
    out = np.floor(255.0 * col).astype(np.uint8)
    out[~known] = 0
    return out


def flow_to_color_tf1(flow, max_flow: float = 256.0) -> np.ndarray:
    """The original test code's colouring: flow [...,2] -> float32 RGB [...,3] in [0,1].

    hue = atan2(v, u) / 2pi mod 1, saturation = clip(8 |w| / max_flow, 0, 1),
    value = clip(8 - saturation, 0, 1) = 1, then HSV -> RGB.  This is the array
    the TF1 code handed to scipy.misc.imsave (which then byte-scaled it).
    """
    flow = np.asarray(flow, np.float64)
    if flow.shape[-1] != 2:
        raise ShapeError(f"flow must have 2 channels in the last axis, got {flow.shape}")
    u, v = flow[..., 0], flow[..., 1]
    max_flow = max(float(max_flow), 1.0)
    hue = np.mod(np.arctan2(v, u) / (2 * np.pi) + 1.0, 1.0)
    sat = np.clip(np.hypot(u, v) * 8.0 / max_flow, 0.0, 1.0)
    val = np.clip(8.0 - sat, 0.0, 1.0)
    return _hsv_to_rgb(hue, sat, val).astype(np.float32)


def _hsv_to_rgb(h, s, v) -> np.ndarray:
    """h, s, v in [0,1] [...] -> RGB [...,3] (the standard hexcone model)."""
    h6 = h * 6.0

    def channel(offset):
        k = np.mod(offset + h6, 6.0)
        return v - v * s * np.clip(np.minimum(k, 4.0 - k), 0.0, 1.0)

    return np.stack([channel(5.0), channel(3.0), channel(1.0)], -1)


def disparity_to_color(disp, max_disp: Optional[float] = None, valid=None) -> np.ndarray:
    """KITTI devkit disparity colours: disp [H,W] -> uint8 RGB [H,W,3].

    0 -> black, rising through blue, red, magenta, green, cyan, yellow to
    white at max_disp (default: the largest valid disparity, at least 1).
    Invalid pixels (``valid`` False or non-finite) are black.
    """
    d = np.asarray(disp, np.float64)
    if d.ndim == 3 and d.shape[-1] == 1:
        d = d[..., 0]
    if d.ndim != 2:
        raise ShapeError(f"disp must have shape [H,W], got {d.shape}")
    ok = np.isfinite(d)
    if valid is not None:
        ok &= np.asarray(valid) > 0
    d = np.where(ok, d, 0.0)
    if max_disp is None or max_disp <= 1:
        max_disp = max(float(d.max()) if d.size else 0.0, 1.0)
    val = np.clip(d / max_disp, 0.0, 1.0)
    weights = _DISP_MAP[:, 3] / _DISP_MAP[:, 3].sum()
    cumsum = np.concatenate([[0.0], np.cumsum(weights[:7])])  # bin starts, 8 values
    i = np.clip(np.searchsorted(cumsum[1:], val, side="right"), 0, 6)
    w = 1.0 - (val - cumsum[i]) / weights[i]
    rgb = w[..., None] * _DISP_MAP[i, :3] + (1.0 - w[..., None]) * _DISP_MAP[i + 1, :3]
    out = np.floor(np.clip(rgb, 0.0, 1.0) * 255.0).astype(np.uint8)
    out[~ok] = 0
    return out


def _error_image(err, gt_mag, valid_occ, valid_noc, log_colors: bool) -> np.ndarray:
    """Devkit errorImage: err, gt_mag [H,W]; masks [H,W] bool -> uint8 RGB [H,W,3]."""
    h, w = err.shape
    occ = np.asarray(valid_occ) > 0
    noc = np.asarray(valid_noc) > 0
    if occ.shape != (h, w) or noc.shape != (h, w):
        raise ShapeError(f"masks must have shape {(h, w)}, got {occ.shape} and {noc.shape}")
    err = np.where(occ, err, 0.0)
    if log_colors:
        with np.errstate(divide="ignore", invalid="ignore"):
            rel = np.where(gt_mag > 0, 20.0 * err / gt_mag, np.inf)
        n_err = np.minimum(err / 3.0, rel)
        idx = np.clip(np.searchsorted(KITTI_LOG_COLORS[:, 1], n_err, side="right"), 0, 9)
        col = KITTI_LOG_COLORS[idx, 2:5]
        col = np.where(noc[..., None], col, np.floor(col * 0.5))
    else:
        g = np.floor(np.minimum(err, 5.0) / 5.0 * 255.0)
        col = np.stack([g, g, g], -1)
        col[~noc, 1:] = 0
    col = col.astype(np.uint8)
    # Each interior valid pixel paints its 3x3 block in scan order, so a pixel
    # ends up with the colour of its last (row-major) valid neighbour.
    src = occ.copy()
    src[0, :] = src[-1, :] = False
    src[:, 0] = src[:, -1] = False
    out = np.zeros((h, w, 3), np.uint8)
    for dv in (-1, 0, 1):
        for du in (-1, 0, 1):
            # out[p] <- col[p + (dv, du)] where that neighbour is a source.
            ys = slice(max(0, -dv), h - max(0, dv))
            xs = slice(max(0, -du), w - max(0, du))
            yq = slice(max(0, dv), h - max(0, -dv))
            xq = slice(max(0, du), w - max(0, -du))
            m = src[yq, xq]
            out[ys, xs][m] = col[yq, xq][m]
    return out


def flow_error_image(pred, gt, valid_occ, valid_noc, log_colors: bool = True) -> np.ndarray:
    """KITTI-style flow error map: pred, gt [H,W,2]; masks [H,W] -> uint8 RGB [H,W,3]."""
    pred, gt = _as_flow(pred), _as_flow(gt)
    if pred.shape != gt.shape:
        raise ShapeError(f"pred has shape {pred.shape}, gt has shape {gt.shape}")
    err = np.sqrt(((pred - gt) ** 2).sum(-1))
    return _error_image(err, np.sqrt((gt ** 2).sum(-1)), valid_occ, valid_noc, log_colors)


def disparity_error_image(pred, gt, valid_occ, valid_noc,
                          log_colors: bool = True) -> np.ndarray:
    """KITTI-style disparity error map: pred, gt [H,W]; masks [H,W] -> uint8 RGB [H,W,3]."""
    pred = np.asarray(pred, np.float64).squeeze()
    gt = np.asarray(gt, np.float64).squeeze()
    if pred.shape != gt.shape or gt.ndim != 2:
        raise ShapeError(f"pred {pred.shape} and gt {gt.shape} must both be [H,W]")
    occ = np.asarray(valid_occ) > 0
    gt = np.where(occ, gt, 0.0)
    return _error_image(np.abs(pred - gt), np.abs(gt), occ, valid_noc, log_colors)
