"""The demo figure: ground truth, teacher and student on shared colour scales, with keys.

Rows (each panel upscaled by a whole factor to at least ``min_width`` px, nearest neighbour,
so every source pixel stays a block of one colour):

1. flow: the left image, the ground-truth flow, the teacher's and the student's flow, all on
   one Middlebury scale (full saturation at the largest ground-truth motion), and the colour
   wheel of that scale;
2. disparity: ground truth, teacher, student on one KITTI disparity scale (0 to the largest
   ground-truth disparity), and its colour bar;
3. errors: teacher and student flow error side by side, then teacher and student disparity
   error, in the KITTI devkit's error colours (one fixed scale), and their colour bar.

Inputs are arrays (:class:`FigureInputs`); :func:`inputs_from_demo` reads them from a demo's
output folder (``images/figure_inputs.npz`` when the demo saved it, else by running the saved
teacher and student on the world's first evaluation sample, as the demo's images do).
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import Dict, List, Tuple

import numpy as np

from flow2stereo_tf.atomic import write_npz
from flow2stereo_tf.data.datasets import eval_samples
from flow2stereo_tf.errors import DataError, ShapeError
from flow2stereo_tf.networks.model_io import load_model
from flow2stereo_tf.serving.predict import predict_disparity, predict_flow
from flow2stereo_tf.visualize import (
    KITTI_LOG_COLORS,
    disparity_error_image,
    disparity_to_color,
    flow_error_image,
    flow_to_color,
)

MODELS = ("teacher", "student")
TITLE_H = 30
GAP = 8
BACKGROUND = 255


@dataclass
class FigureInputs:
    """One evaluation pair: ``image`` [H,W,3] uint8; ``flow_gt`` [H,W,2], ``disp_gt`` [H,W];
    masks [H,W] bool (``*_occ``: every pixel with ground truth, ``*_noc``: the visible ones);
    ``flows[name]`` [H,W,2] and ``disps[name]`` [H,W] per model in MODELS."""
    image: np.ndarray
    flow_gt: np.ndarray
    flow_valid_occ: np.ndarray
    flow_valid_noc: np.ndarray
    disp_gt: np.ndarray
    disp_valid_occ: np.ndarray
    disp_valid_noc: np.ndarray
    flows: Dict[str, np.ndarray]
    disps: Dict[str, np.ndarray]


@dataclass
class Panel:
    """Where a panel sits in the figure: its name, title, grid row and column, and pixel box."""
    name: str
    title: str
    row: int
    col: int
    y: int
    x: int
    h: int
    w: int


# ---------------------------------------------------------------------------- scales

def shared_flow_scale(inputs: FigureInputs) -> float:
    """The radius of full saturation for every flow panel: the largest valid ground-truth |w|."""
    mag = np.hypot(inputs.flow_gt[..., 0], inputs.flow_gt[..., 1])
    valid = np.asarray(inputs.flow_valid_occ) > 0
    return float(mag[valid].max()) if valid.any() else 1.0


def shared_disparity_scale(inputs: FigureInputs) -> float:
    """The disparity of the white end of every disparity panel: the largest valid ground truth."""
    valid = np.asarray(inputs.disp_valid_occ) > 0
    return max(float(np.asarray(inputs.disp_gt)[valid].max()) if valid.any() else 1.0, 1.0)


def upscale_factor(width: int, min_width: int) -> int:
    """The smallest whole factor that makes ``width`` at least ``min_width``."""
    return max(1, math.ceil(min_width / max(width, 1)))


def upscale(rgb: np.ndarray, factor: int) -> np.ndarray:
    """[H,W,3] -> [factor*H, factor*W, 3], each pixel a factor x factor block."""
    return np.repeat(np.repeat(rgb, factor, axis=0), factor, axis=1)


def _epe(pred, gt, valid) -> float:
    diff = np.asarray(pred, np.float64) - np.asarray(gt, np.float64)
    err = np.sqrt((diff ** 2).sum(-1)) if diff.ndim == 3 else np.abs(diff)
    valid = np.asarray(valid) > 0
    return float(err[valid].mean()) if valid.any() else float("nan")


# ---------------------------------------------------------------------------- keys

def color_wheel(size: int, max_flow: float) -> np.ndarray:
    """The flow colours of every vector up to ``max_flow`` in a disc of ``size`` px (the
    centre is zero motion, the rim is ``max_flow``), white outside."""
    c = (size - 1) / 2.0
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float64)
    u, v = (xx - c) / c * max_flow, (yy - c) / c * max_flow
    inside = np.hypot(u, v) <= max_flow
    rgb = flow_to_color(np.stack([u, v], -1), max_flow=max_flow)
    rgb[~inside] = BACKGROUND
    return rgb


def disparity_bar(h: int, w: int, max_disp: float) -> np.ndarray:
    """A vertical bar of the disparity colours, 0 at the bottom, ``max_disp`` at the top."""
    column = np.linspace(max_disp, 0.0, h)[:, None].repeat(w, 1)
    return disparity_to_color(column, max_disp=max_disp)


def error_bar(h: int, w: int) -> np.ndarray:
    """The KITTI error colours as a vertical bar, one band per bin, small errors at the bottom."""
    n = len(KITTI_LOG_COLORS)
    rows = (np.arange(h) * n // h)[::-1]
    return KITTI_LOG_COLORS[rows, 2:5].astype(np.uint8)[:, None, :].repeat(w, 1)


# ---------------------------------------------------------------------------- layout

def panels(inputs: FigureInputs, max_flow: float, max_disp: float) -> List[List[Tuple[str, str, np.ndarray]]]:
    """Rows of (name, title, uint8 image at the source size) - the figure before upscaling."""
    f_occ, f_noc = inputs.flow_valid_occ, inputs.flow_valid_noc
    d_occ, d_noc = inputs.disp_valid_occ, inputs.disp_valid_noc
    flow_row = [("image", "left image (t)", np.asarray(inputs.image, np.uint8)),
                ("gt_flow", "ground-truth flow", flow_to_color(inputs.flow_gt, max_flow, valid=f_occ))]
    disp_row = [("gt_disparity", "ground-truth disparity",
                 disparity_to_color(inputs.disp_gt, max_disp, valid=d_occ))]
    err_row = []
    for m in MODELS:
        flow_row.append((f"{m}_flow", f"{m} flow", flow_to_color(inputs.flows[m], max_flow)))
        disp_row.append((f"{m}_disparity", f"{m} disparity", disparity_to_color(inputs.disps[m], max_disp)))
    for m in MODELS:
        epe = _epe(inputs.flows[m], inputs.flow_gt, f_occ)
        err_row.append((f"{m}_flow_error", f"{m} flow error (EPE {epe:.2f} px)",
                        flow_error_image(inputs.flows[m], inputs.flow_gt, f_occ, f_noc)))
    for m in MODELS:
        epe = _epe(inputs.disps[m], inputs.disp_gt, d_occ)
        err_row.append((f"{m}_disparity_error", f"{m} disparity error (EPE {epe:.2f} px)",
                        disparity_error_image(inputs.disps[m], inputs.disp_gt, d_occ, d_noc)))
    return [flow_row, disp_row, err_row]


def _put_text(img: np.ndarray, text: str, x: int, y: int, scale: float = 0.5) -> None:
    import cv2
    cv2.putText(img, text, (x, y), cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), 1, cv2.LINE_AA)


def _legend(kind: str, h: int, max_flow: float, max_disp: float) -> Tuple[np.ndarray, str]:
    """A legend panel of height ``h`` (white, with its key and tick labels) and its title."""
    width = 200
    out = np.full((h, width, 3), BACKGROUND, np.uint8)
    if kind == "wheel":
        size = min(h - 4, width - 4)
        wheel = color_wheel(size, max_flow)
        y0, x0 = (h - size) // 2, (width - size) // 2
        out[y0:y0 + size, x0:x0 + size] = wheel
        return out, f"flow colours (rim = {max_flow:.1f} px)"
    bar_w, x0 = 28, 10
    if kind == "disparity":
        out[:, x0:x0 + bar_w] = disparity_bar(h, bar_w, max_disp)
        for frac in (0.0, 0.5, 1.0):
            y = int(round((1 - frac) * (h - 1)))
            _put_text(out, f"{frac * max_disp:.1f} px", x0 + bar_w + 8, min(max(y + 5, 12), h - 3))
        return out, "disparity"
    out[:, x0:x0 + bar_w] = error_bar(h, bar_w)
    n = len(KITTI_LOG_COLORS)
    for i in (0, 4, 5, n - 1):  # the lowest bin, the two around the threshold, the top bin
        lo = KITTI_LOG_COLORS[i, 0]
        label = "< 1/16" if i == 0 else f">= {lo:g}"
        y = int((n - 1 - i + 0.5) * h / n)
        _put_text(out, label, x0 + bar_w + 8, min(max(y + 5, 12), h - 3), 0.45)
    return out, "error / (3 px or 5 %)"


def build_figure(inputs: FigureInputs, min_width: int = 384) -> Tuple[np.ndarray, List[Panel]]:
    """The figure as uint8 RGB and where each panel (and legend) sits in it."""
    for m in MODELS:
        if m not in inputs.flows or m not in inputs.disps:
            raise DataError(f"the figure needs the {m}'s flow and disparity")
    h, w = np.asarray(inputs.flow_gt).shape[:2]
    if np.asarray(inputs.image).shape[:2] != (h, w):
        raise ShapeError(f"image {np.asarray(inputs.image).shape} and flow {(h, w)} differ in size")
    max_flow, max_disp = shared_flow_scale(inputs), shared_disparity_scale(inputs)
    k = upscale_factor(w, min_width)
    ph, pw = k * h, k * w
    rows = panels(inputs, max_flow, max_disp)
    legends = ("wheel", "disparity", "error")
    legend_w = 200
    n_cols = max(len(r) for r in rows)
    width = GAP + n_cols * (pw + GAP) + legend_w + GAP
    height = GAP + len(rows) * (TITLE_H + ph + GAP)
    fig = np.full((height, width, 3), BACKGROUND, np.uint8)
    layout = []
    for r, row in enumerate(rows):
        y = GAP + r * (TITLE_H + ph + GAP) + TITLE_H
        for c, (name, title, img) in enumerate(row):
            x = GAP + c * (pw + GAP)
            fig[y:y + ph, x:x + pw] = upscale(img, k)
            _put_text(fig, title, x, y - 9)
            layout.append(Panel(name, title, r, c, y, x, ph, pw))
        legend, title = _legend(legends[r], ph, max_flow, max_disp)
        x = GAP + n_cols * (pw + GAP)
        fig[y:y + ph, x:x + legend_w] = legend
        _put_text(fig, title, x, y - 9)
        layout.append(Panel(f"legend_{legends[r]}", title, r, n_cols, y, x, ph, legend_w))
    return fig, layout


# ---------------------------------------------------------------------------- the demo's folder

INPUTS_FILE = os.path.join("images", "figure_inputs.npz")


def save_inputs(path: str, inputs: FigureInputs) -> str:
    """Write the arrays of a figure to one .npz (what the demo can save next to its images)."""
    arrays = {k: getattr(inputs, k) for k in ("image", "flow_gt", "flow_valid_occ", "flow_valid_noc",
                                               "disp_gt", "disp_valid_occ", "disp_valid_noc")}
    for m in MODELS:
        arrays[f"{m}_flow"] = inputs.flows[m]
        arrays[f"{m}_disparity"] = inputs.disps[m]
    return write_npz(path, arrays)


def load_inputs(path: str) -> FigureInputs:
    with np.load(path) as z:
        a = {k: z[k] for k in z.files}
    missing = [k for k in ("image", "flow_gt", "disp_gt", *(f"{m}_flow" for m in MODELS)) if k not in a]
    if missing:
        raise DataError(f"{path}: missing arrays {', '.join(missing)}")
    return FigureInputs(a["image"], a["flow_gt"], a["flow_valid_occ"], a["flow_valid_noc"],
                        a["disp_gt"], a["disp_valid_occ"], a["disp_valid_noc"],
                        {m: a[f"{m}_flow"] for m in MODELS}, {m: a[f"{m}_disparity"] for m in MODELS})


def inputs_from_demo(demo_out: str) -> FigureInputs:
    """The figure's arrays from a ``flow2stereo demo`` output folder (see the module docstring)."""
    saved = os.path.join(demo_out, INPUTS_FILE)
    if os.path.isfile(saved):
        return load_inputs(saved)
    for sub in ("world", *MODELS):
        if not os.path.isdir(os.path.join(demo_out, sub)):
            raise DataError(f"{demo_out} is not a finished demo folder: {sub}/ is missing")
    sample = eval_samples(os.path.join(demo_out, "world"), "synthetic")[0].load()
    flows, disps = {}, {}
    for m in MODELS:
        model = load_model(os.path.join(demo_out, m))
        flows[m] = predict_flow(model, sample["image_1"], sample["image_3"])
        disps[m] = np.asarray(predict_disparity(model, sample["image_1"], sample["image_2"])).squeeze()
    return FigureInputs(sample["image_1"], sample["flow_gt"], sample["flow_valid_occ"],
                        sample["flow_valid_noc"], sample["disp_gt"], sample["disp_valid_occ"],
                        sample["disp_valid_noc"], flows, disps)
