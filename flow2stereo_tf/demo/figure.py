"""The demo figure: ground truth, teacher and student on shared colour scales, with keys.

A title band (world, evaluation scene, training steps), then three rows of panels upscaled by a
whole factor, nearest neighbour: flow (left image, ground truth, teacher, student, colour wheel),
disparity (right image, the same, colour bar), and the KITTI devkit's error images of both, then
the labelled error key and notes (darkened pixels; a panel's EPE is one scene, the table pools
all).  :func:`inputs_from_demo` reads the arrays from a demo's output folder
(``images/figure_inputs.npz``, else by running its saved models) and :func:`with_demo_info` adds
the sample, steps and pooled EPEs of its ``summary.json``.
"""
from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field, replace
from typing import Dict, List, Optional, Tuple

import numpy as np

from flow2stereo_tf.atomic import write_npz
from flow2stereo_tf.data.datasets import eval_samples
from flow2stereo_tf.errors import DataError, ShapeError
from flow2stereo_tf.networks.model_io import load_model
from flow2stereo_tf.serving.predict import predict_disparity, predict_flow
from flow2stereo_tf.storage.checkpoints import checkpoint_dir, checkpoint_number, checkpoint_prefixes
from flow2stereo_tf.visualize import (
    KITTI_LOG_COLORS,
    disparity_error_image,
    disparity_to_color,
    flow_error_image,
    flow_to_color,
)

MODELS = ("teacher", "student")
STAGES = {"teacher": "stage 1, L_p", "student": "stage 2, v3"}
TITLE_H = 30
GAP = 8
BACKGROUND = 255
LEGEND_W = 200
LINE_H = 22          # one line of text in the title band and the notes
KEY_H = 26           # the error key's colour strip
KEY_TITLE = ("error key of the error maps: n = error / max(3 px, 5 % of the true motion or "
             "disparity); n >= 1 is a KITTI outlier (Fl, D1)")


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
    right_image: Optional[np.ndarray] = None   # [H,W,3] uint8, the right image at t
    sample: str = ""                           # the evaluation scene's name, e.g. 000000
    steps: Dict[str, int] = field(default_factory=dict)        # training steps per model
    pooled_epe: Dict[str, Dict[str, float]] = field(default_factory=dict)  # {model: {flow, disparity}}
    pairs: int = 0                             # how many scenes (pairs) the pooled EPEs cover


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


def epe(pred, gt, valid) -> float:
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


def _fraction(x: float) -> str:
    """0.0625 -> "1/16", 2.0 -> "2"."""
    if x >= 1 or x == 0:
        return f"{x:g}"
    return f"1/{round(1 / x):d}"


def error_key_labels() -> List[str]:
    """One label per colour of the KITTI error scale: its range of the normalised error
    n = error / max(3 px, 5 % of |ground truth|) ("< 1/16", "1/16-1/8", ..., ">= 16")."""
    labels = []
    for lo, hi in KITTI_LOG_COLORS[:, :2]:
        if lo == 0:
            labels.append(f"< {_fraction(hi)}")
        elif not np.isfinite(hi):
            labels.append(f">= {_fraction(lo)}")
        else:
            labels.append(f"{_fraction(lo)}-{_fraction(hi)}")
    return labels


# ---------------------------------------------------------------------------- layout

def panels(inputs: FigureInputs, max_flow: float, max_disp: float) -> List[List[Tuple[str, str, np.ndarray]]]:
    """Rows of (name, title, uint8 image at the source size) - the figure before upscaling."""
    f_occ, f_noc = inputs.flow_valid_occ, inputs.flow_valid_noc
    d_occ, d_noc = inputs.disp_valid_occ, inputs.disp_valid_noc
    flow_row = [("image", "left image (t)", np.asarray(inputs.image, np.uint8)),
                ("gt_flow", "ground-truth flow", flow_to_color(inputs.flow_gt, max_flow, valid=f_occ))]
    right = inputs.right_image if inputs.right_image is not None else inputs.image
    disp_row = [("right_image", "right image (t)" if inputs.right_image is not None else "left image (t)",
                 np.asarray(right, np.uint8)),
                ("gt_disparity", "ground-truth disparity",
                 disparity_to_color(inputs.disp_gt, max_disp, valid=d_occ))]
    err_row = []
    for m in MODELS:
        flow_row.append((f"{m}_flow", f"{m} flow", flow_to_color(inputs.flows[m], max_flow)))
        disp_row.append((f"{m}_disparity", f"{m} disparity", disparity_to_color(inputs.disps[m], max_disp)))
    for m in MODELS:
        e = epe(inputs.flows[m], inputs.flow_gt, f_occ)
        err_row.append((f"{m}_flow_error", f"{m} flow error (EPE {e:.2f} px)",
                        flow_error_image(inputs.flows[m], inputs.flow_gt, f_occ, f_noc)))
    for m in MODELS:
        e = epe(inputs.disps[m], inputs.disp_gt, d_occ)
        err_row.append((f"{m}_disparity_error", f"{m} disparity error (EPE {e:.2f} px)",
                        disparity_error_image(inputs.disps[m], inputs.disp_gt, d_occ, d_noc)))
    return [flow_row, disp_row, err_row]


def _put_text(img: np.ndarray, text: str, x: int, y: int, scale: float = 0.5) -> None:
    import cv2
    cv2.putText(img, text, (x, y), cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), 1, cv2.LINE_AA)


def _text_width(text: str, scale: float) -> int:
    import cv2
    return cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)[0][0]


def _legend(kind: str, h: int, max_flow: float, max_disp: float) -> Tuple[np.ndarray, str]:
    """A legend panel of height ``h`` (white, with its key and tick labels) and its title."""
    out = np.full((h, LEGEND_W, 3), BACKGROUND, np.uint8)
    if kind == "wheel":
        size = min(h - 4, LEGEND_W - 4)
        wheel = color_wheel(size, max_flow)
        y0, x0 = (h - size) // 2, (LEGEND_W - size) // 2
        out[y0:y0 + size, x0:x0 + size] = wheel
        return out, f"flow colours (rim = {max_flow:.1f} px)"
    if kind == "disparity":
        bar_w, x0 = 28, 10
        out[:, x0:x0 + bar_w] = disparity_bar(h, bar_w, max_disp)
        for frac in (0.0, 0.5, 1.0):
            y = int(round((1 - frac) * (h - 1)))
            _put_text(out, f"{frac * max_disp:.1f} px", x0 + bar_w + 8, min(max(y + 5, 12), h - 3))
        return out, "disparity"
    # What a pixel of an error map is: an example colour (n in 1/2-1) as drawn where the pixel
    # is visible, where it is occluded (the devkit's half brightness), and where no GT exists.
    colour = KITTI_LOG_COLORS[4, 2:5]
    swatches = (("visible", colour), ("occluded (darkened)", np.floor(colour * 0.5)),
                ("no ground truth", np.zeros(3)))
    step = max(h // len(swatches), 1)
    for i, (label, rgb) in enumerate(swatches):
        y0 = i * step + (step - 20) // 2
        out[y0:y0 + 20, 6:30] = rgb.astype(np.uint8)
        out[y0:y0 + 20, 6] = out[y0:y0 + 20, 29] = out[y0, 6:30] = out[y0 + 19, 6:30] = 128
        _put_text(out, label, 36, y0 + 15, 0.45)
    return out, "an error map's pixels"


def title_lines(inputs: FigureInputs, h: int, w: int, k: int) -> List[str]:
    """The title band: what world, which pair, how many steps, how the panels are scaled."""
    pair = (f"evaluation scene {inputs.sample} (frames 10, 11)" if inputs.sample
            else "its first evaluation scene (frames 10, 11)")
    trained = "; ".join(f"{m} ({STAGES[m]}) trained {inputs.steps[m]} steps" if m in inputs.steps
                        else f"{m} ({STAGES[m]})" for m in MODELS)
    return [f"flow2stereo demo on the synthetic world (KITTI 2015 layout), {pair}: "
            "flow left t -> t+1, disparity left -> right at t",
            f"{trained}; every panel is the {h}x{w} frame upscaled {k}x, nearest neighbour"]


def note_lines(inputs: FigureInputs) -> List[str]:
    """The notes under the error key: the key's scale, the darkened pixels, the titles' EPEs."""
    lines = ["darkened (half brightness): occluded pixels - ground truth exists, but the match is "
             "hidden or outside the other image (not in noc); black: no ground truth. "
             "The devkit paints each pixel 3x3.",
             "EPE in a title: this scene alone, over every pixel with ground truth. The table pools "
             + (f"all {inputs.pairs} scenes" if inputs.pairs else "every evaluation scene")
             + ", so one scene can order teacher and student differently."]
    if all(m in inputs.pooled_epe for m in MODELS):
        pooled = ", ".join(f"{m} flow {inputs.pooled_epe[m]['flow']:.2f} / disparity "
                           f"{inputs.pooled_epe[m]['disparity']:.2f} px" for m in MODELS)
        lines.append(f"The table's EPE-all over those scenes: {pooled}.")
    return lines


def _error_key(width: int) -> np.ndarray:
    """The error key: one labelled band per colour of the KITTI error scale, ``width`` px wide."""
    n = len(KITTI_LOG_COLORS)
    out = np.full((KEY_H + LINE_H, width, 3), BACKGROUND, np.uint8)
    labels = error_key_labels()
    for i in range(n):
        x0, x1 = i * width // n, (i + 1) * width // n
        out[:KEY_H, x0:x1 - 2] = KITTI_LOG_COLORS[i, 2:5].astype(np.uint8)
        tx = x0 + max((x1 - x0 - _text_width(labels[i], 0.5)) // 2, 0)
        _put_text(out, labels[i], tx, KEY_H + LINE_H - 6)
    return out


def build_figure(inputs: FigureInputs, min_width: int = 384) -> Tuple[np.ndarray, List[Panel]]:
    """The figure as uint8 RGB and where each panel, legend and key sits in it."""
    for m in MODELS:
        if m not in inputs.flows or m not in inputs.disps:
            raise DataError(f"the figure needs the {m}'s flow and disparity")
    h, w = np.asarray(inputs.flow_gt).shape[:2]
    for name, img in (("image", inputs.image), ("right_image", inputs.right_image)):
        if img is not None and np.asarray(img).shape[:2] != (h, w):
            raise ShapeError(f"{name} {np.asarray(img).shape} and flow {(h, w)} differ in size")
    max_flow, max_disp = shared_flow_scale(inputs), shared_disparity_scale(inputs)
    k = upscale_factor(w, min_width)
    ph, pw = k * h, k * w
    rows = panels(inputs, max_flow, max_disp)
    legends = ("wheel", "disparity", "error")
    n_cols = max(len(r) for r in rows)
    width = GAP + n_cols * (pw + GAP) + LEGEND_W + GAP
    titles = title_lines(inputs, h, w, k)
    notes = note_lines(inputs)
    top = GAP + len(titles) * LINE_H
    key_y = top + len(rows) * (TITLE_H + ph + GAP) + TITLE_H
    height = key_y + KEY_H + LINE_H + GAP + len(notes) * LINE_H + GAP
    fig = np.full((height, width, 3), BACKGROUND, np.uint8)
    for i, line in enumerate(titles):
        _put_text(fig, line, GAP, GAP + (i + 1) * LINE_H - 6, 0.6 if i == 0 else 0.5)
    layout = []
    for r, row in enumerate(rows):
        y = top + r * (TITLE_H + ph + GAP) + TITLE_H
        for c, (name, title, img) in enumerate(row):
            x = GAP + c * (pw + GAP)
            fig[y:y + ph, x:x + pw] = upscale(img, k)
            _put_text(fig, title, x, y - 9)
            layout.append(Panel(name, title, r, c, y, x, ph, pw))
        legend, title = _legend(legends[r], ph, max_flow, max_disp)
        x = GAP + n_cols * (pw + GAP)
        fig[y:y + ph, x:x + LEGEND_W] = legend
        _put_text(fig, title, x, y - 9)
        layout.append(Panel(f"legend_{legends[r]}", title, r, n_cols, y, x, ph, LEGEND_W))
    key_w = n_cols * (pw + GAP) - GAP
    key = _error_key(key_w)
    fig[key_y:key_y + key.shape[0], GAP:GAP + key_w] = key
    _put_text(fig, KEY_TITLE, GAP, key_y - 9)
    layout.append(Panel("error_key", KEY_TITLE, len(rows), 0, key_y, GAP, KEY_H, key_w))
    for i, line in enumerate(notes):
        _put_text(fig, line, GAP, key_y + KEY_H + LINE_H + GAP + (i + 1) * LINE_H - 6)
    return fig, layout


# ---------------------------------------------------------------------------- the demo's folder

INPUTS_FILE = os.path.join("images", "figure_inputs.npz")
_ARRAYS = ("image", "flow_gt", "flow_valid_occ", "flow_valid_noc", "disp_gt", "disp_valid_occ",
           "disp_valid_noc")


def save_inputs(path: str, inputs: FigureInputs) -> str:
    """Write the arrays of a figure (and what its title names) to one .npz."""
    arrays = {k: getattr(inputs, k) for k in _ARRAYS}
    for m in MODELS:
        arrays[f"{m}_flow"] = inputs.flows[m]
        arrays[f"{m}_disparity"] = inputs.disps[m]
    if inputs.right_image is not None:
        arrays["right_image"] = inputs.right_image
    arrays["info"] = np.array(json.dumps({"sample": inputs.sample, "steps": inputs.steps,
                                          "pooled_epe": inputs.pooled_epe, "pairs": inputs.pairs}))
    return write_npz(path, arrays)


def load_inputs(path: str) -> FigureInputs:
    with np.load(path) as z:
        a = {k: z[k] for k in z.files}
    missing = [k for k in ("image", "flow_gt", "disp_gt", *(f"{m}_flow" for m in MODELS)) if k not in a]
    if missing:
        raise DataError(f"{path}: missing arrays {', '.join(missing)}")
    info = json.loads(str(a["info"])) if "info" in a else {}
    return FigureInputs(*(a[k] for k in _ARRAYS),
                        {m: a[f"{m}_flow"] for m in MODELS}, {m: a[f"{m}_disparity"] for m in MODELS},
                        right_image=a.get("right_image"), sample=info.get("sample", ""),
                        steps=info.get("steps", {}), pooled_epe=info.get("pooled_epe", {}),
                        pairs=info.get("pairs", 0))


def _trained_steps(run_folder: str) -> Optional[int]:
    """The step of a run folder's newest checkpoint (by name; the figure reads no weights)."""
    folder = checkpoint_dir(run_folder)
    prefixes = checkpoint_prefixes(folder) if os.path.isdir(folder) else []
    return checkpoint_number(prefixes[0]) if prefixes else None


def with_demo_info(inputs: FigureInputs, demo_out: str, summary: bool = True) -> FigureInputs:
    """``inputs`` with what the demo folder tells about them: the evaluation scene's name and
    right image (the world's first evaluation sample, which the demo draws), each model's
    trained steps (its newest checkpoint) and, with ``summary`` and once ``summary.json``
    exists, the pooled EPE-all of teacher and student and how many pairs they cover (the
    demo itself draws before it writes its summary, so it passes False: an older summary in
    the folder may be of another run)."""
    info = {}
    world = os.path.join(demo_out, "world")
    if os.path.isdir(world):
        first = eval_samples(world, "synthetic")[0]
        info["sample"] = first.name
        if inputs.right_image is None:
            info["right_image"] = first.load()["image_2"]
    steps = {m: _trained_steps(os.path.join(demo_out, m)) for m in MODELS}
    info["steps"] = {m: n for m, n in steps.items() if n is not None} or inputs.steps
    summary_path = os.path.join(demo_out, "summary.json")
    if summary and os.path.isfile(summary_path):
        with open(summary_path, encoding="utf-8") as f:
            summary = json.load(f)
        if all(m in summary for m in MODELS):
            info["pooled_epe"] = {m: {"flow": summary[m]["flow"]["EPE-all"],
                                      "disparity": summary[m]["stereo"]["EPE-all"]} for m in MODELS}
            info["pairs"] = int(summary["student"].get("protocol", {}).get("num_images", 0))
    return replace(inputs, **info)


def inputs_from_demo(demo_out: str) -> FigureInputs:
    """The figure's arrays from a ``flow2stereo demo`` output folder (see the module docstring)."""
    saved = os.path.join(demo_out, INPUTS_FILE)
    if os.path.isfile(saved):
        return with_demo_info(load_inputs(saved), demo_out)
    for sub in ("world", *MODELS):
        if not os.path.isdir(os.path.join(demo_out, sub)):
            raise DataError(f"{demo_out} is not a finished demo folder: {sub}/ is missing")
    sample = eval_samples(os.path.join(demo_out, "world"), "synthetic")[0].load()
    flows, disps = {}, {}
    for m in MODELS:
        model = load_model(os.path.join(demo_out, m))
        flows[m] = predict_flow(model, sample["image_1"], sample["image_3"])
        disps[m] = np.asarray(predict_disparity(model, sample["image_1"], sample["image_2"])).squeeze()
    return with_demo_info(FigureInputs(sample["image_1"], sample["flow_gt"], sample["flow_valid_occ"],
                                       sample["flow_valid_noc"], sample["disp_gt"], sample["disp_valid_occ"],
                                       sample["disp_valid_noc"], flows, disps,
                                       right_image=sample["image_2"]), demo_out)
