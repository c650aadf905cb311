"""Statistics of a synthetic (or any KITTI-2015-layout) ground truth: how hard is the world?

Pure numpy: per-frame counts from the benchmark GT (flow 10->11, disparity of frame 10),
merged over scenes, and a text report.  Used by ``render_world`` (written into
``world.json``) and by ``tools/experiments/synthetic_stats.py`` (re-computed from the PNG files).
"""
from __future__ import annotations

from typing import Dict, List, Optional

import numpy as np

# Displacement histogram bin edges in pixels (the last bin is open).
BINS = (0.0, 1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0, 128.0, np.inf)
# Local standard deviation (0..255 grey, 5x5 window after a 3x3 blur) below which a pixel
# counts as textureless: census transforms see mostly noise there.
TEXTURELESS_STD = 3.0


def _box(a: np.ndarray, r: int) -> np.ndarray:
    """Mean over a (2r+1)^2 window with edge replication, [H, W] -> [H, W]."""
    p = np.pad(a, r, mode="edge")
    c = np.cumsum(np.cumsum(p, axis=0), axis=1)
    c = np.pad(c, ((1, 0), (1, 0)))
    k = 2 * r + 1
    return (c[k:, k:] - c[:-k, k:] - c[k:, :-k] + c[:-k, :-k]) / (k * k)


def textureless_mask(image: np.ndarray) -> np.ndarray:
    """[H, W, 3] uint8 -> [H, W] bool: local grey standard deviation < TEXTURELESS_STD."""
    grey = _box(image.astype(np.float64).mean(axis=2), 1)
    var = _box(grey ** 2, 2) - _box(grey, 2) ** 2
    return np.sqrt(np.maximum(var, 0.0)) < TEXTURELESS_STD


def frame_statistics(flow, flow_occ, flow_noc, disp, disp_occ, disp_noc, obj_map, image,
                     textureless_gt: Optional[np.ndarray] = None) -> Dict[str, object]:
    """Counts for one benchmark frame.

    flow [H, W, 2] with masks flow_occ / flow_noc [H, W]; disp [H, W] with disp_occ /
    disp_noc; obj_map [H, W] (0 = background); image [H, W, 3] uint8 (left frame 10);
    textureless_gt [H, W] bool (the renderer's own flag) or None.
    """
    h, w = flow.shape[:2]
    mag = np.linalg.norm(flow, axis=-1)[flow_occ]
    dvals = disp[disp_occ]
    y, x = np.mgrid[0:h, 0:w]
    tx, ty = x + flow[..., 0], y + flow[..., 1]
    outside = flow_occ & ((tx < 0) | (tx > w - 1) | (ty < 0) | (ty > h - 1))
    out = dict(
        pixels=int(h * w),
        flow_hist=np.histogram(mag, BINS)[0].astype(int).tolist(),
        disp_hist=np.histogram(dvals, BINS)[0].astype(int).tolist(),
        flow_occ=int(flow_occ.sum()), flow_noc=int(flow_noc.sum()), flow_outside=int(outside.sum()),
        disp_occ=int(disp_occ.sum()), disp_noc=int(disp_noc.sum()),
        moving=int((obj_map > 0).sum()), textureless_image=int(textureless_mask(image).sum()),
        flow_magnitudes=mag.astype(np.float32), disparities=dvals.astype(np.float32))
    if textureless_gt is not None:
        out["textureless_gt"] = int(textureless_gt.sum())
    return out


def merge_statistics(frames: List[Dict[str, object]]) -> Dict[str, object]:
    """Sum per-frame counts into fractions, histograms and percentiles (JSON-friendly)."""
    def total(key):
        return sum(f[key] for f in frames)

    pixels = total("pixels")
    mags = np.concatenate([f["flow_magnitudes"] for f in frames]) if frames else np.zeros(0)
    disps = np.concatenate([f["disparities"] for f in frames]) if frames else np.zeros(0)

    def pct(a):
        if len(a) == 0:
            return {}
        q = np.percentile(a, [50, 90, 99])
        return dict(mean=round(float(a.mean()), 3), median=round(float(q[0]), 3),
                    p90=round(float(q[1]), 3), p99=round(float(q[2]), 3), max=round(float(a.max()), 3))

    flow_occ, disp_occ = max(total("flow_occ"), 1), max(total("disp_occ"), 1)
    summary = dict(
        frames=len(frames),
        bins=[b if np.isfinite(b) else "inf" for b in BINS],
        flow_hist=np.sum([f["flow_hist"] for f in frames], axis=0).astype(int).tolist(),
        disp_hist=np.sum([f["disp_hist"] for f in frames], axis=0).astype(int).tolist(),
        flow_magnitude=pct(mags), disparity=pct(disps),
        flow_gt_density=round(total("flow_occ") / pixels, 4),
        flow_occluded_fraction=round(1.0 - total("flow_noc") / flow_occ, 4),
        flow_outside_fraction=round(total("flow_outside") / flow_occ, 4),
        disp_occluded_fraction=round(1.0 - total("disp_noc") / disp_occ, 4),
        moving_object_fraction=round(total("moving") / pixels, 4),
        textureless_fraction_image=round(total("textureless_image") / pixels, 4),
    )
    if frames and all("textureless_gt" in f for f in frames):
        summary["textureless_fraction_surface"] = round(total("textureless_gt") / pixels, 4)
    return summary


def format_statistics(summary: Dict[str, object]) -> str:
    """A readable report of :func:`merge_statistics`' output."""
    bins = summary["bins"]
    labels = [f"{bins[i]:g}-{bins[i + 1]}" if bins[i + 1] != "inf" else f">={bins[i]:g}"
              for i in range(len(bins) - 1)]
    lines = [f"frames: {summary['frames']}"]
    for name, key in (("flow 10->11 |w| (px, occ pixels)", "flow_hist"),
                      ("disparity frame 10 (px, occ pixels)", "disp_hist")):
        hist = np.asarray(summary[key], dtype=float)
        frac = hist / max(hist.sum(), 1)
        lines.append(name + ":")
        for lab, n, fr in zip(labels, hist, frac):
            lines.append(f"  {lab:>9} {int(n):>9d} {100 * fr:6.2f}% " + "#" * int(round(50 * fr)))
    for key in ("flow_magnitude", "disparity"):
        lines.append(f"{key}: " + ", ".join(f"{k} {v}" for k, v in summary[key].items()))
    for key in ("flow_gt_density", "flow_occluded_fraction", "flow_outside_fraction",
                "disp_occluded_fraction", "moving_object_fraction", "textureless_fraction_image",
                "textureless_fraction_surface"):
        if key in summary:
            lines.append(f"{key}: {summary[key]}")
    return "\n".join(lines)
