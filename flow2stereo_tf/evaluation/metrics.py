"""KITTI-style metrics for optical flow and disparity (EPE, Fl, D1; all/noc/occ; fg/bg)."""
from __future__ import annotations

from typing import Dict, List, Optional, Tuple

import numpy as np

from flow2stereo_tf.errors import ConfigError, DataError, ShapeError

FLOW_KEYS = ("EPE-all", "EPE-noc", "EPE-occ", "Fl-all", "Fl-noc", "Fl-fg", "Fl-bg")
STEREO_KEYS = ("EPE-all", "EPE-noc", "EPE-occ", "D1-all", "D1-noc")
ABS_THRESH = 3.0   # KITTI devkit ABS_THRESH
REL_THRESH = 0.05  # KITTI devkit REL_THRESH
OUTLIER_RULES = ("paper", "absolute")
AGGREGATIONS = ("pooled", "per_image")

# Region name -> (EPE key, outlier key or None) for each kind.
_FLOW_REGIONS = {"all": ("EPE-all", "Fl-all"), "noc": ("EPE-noc", "Fl-noc"),
                 "occ": ("EPE-occ", None), "fg": (None, "Fl-fg"), "bg": (None, "Fl-bg")}
_STEREO_REGIONS = {"all": ("EPE-all", "D1-all"), "noc": ("EPE-noc", "D1-noc"),
                   "occ": ("EPE-occ", None)}

# (sum of errors, number of outliers, number of pixels) of one region.
Stats = Tuple[float, int, int]


# ----------------------------------------------------------------- checks
def _mask(name: str, mask, shape: Tuple[int, int]) -> np.ndarray:
    """Any 0/1 or bool array [H,W] (or [H,W,1]) -> bool [H,W]."""
    m = np.asarray(mask)
    if m.ndim == 3 and m.shape[-1] == 1:
        m = m[..., 0]
    if m.shape != shape:
        raise ShapeError(f"{name} has shape {m.shape}, expected {shape}")
    return m > 0


def _outliers(err: np.ndarray, gt_mag: np.ndarray, rule: str) -> np.ndarray:
    """err, gt_mag [...] float64 -> bool [...]; strict inequalities as in the devkit."""
    if rule == "paper":
        # The TF1 compute_Fl form: err / max(|gt|, 1e-12) > 0.05.
        return (err > ABS_THRESH) & (err / np.maximum(gt_mag, 1e-12) > REL_THRESH)
    if rule == "absolute":
        return err > ABS_THRESH
    raise ConfigError(f"outlier_rule must be one of {OUTLIER_RULES}, got {rule!r}")


def _region_stats(err: np.ndarray, out: np.ndarray, region: np.ndarray) -> Stats:
    return float(err[region].sum()), int(out[region].sum()), int(region.sum())


def _regions(valid_occ: np.ndarray, valid_noc: np.ndarray) -> Dict[str, np.ndarray]:
    all_ = valid_occ
    noc = valid_noc & valid_occ
    return {"all": all_, "noc": noc, "occ": all_ & ~noc}


def _check_finite(name: str, pred: np.ndarray, region: np.ndarray) -> None:
    if not np.isfinite(pred[region]).all():
        raise DataError(f"{name} has NaN or Inf values inside the ground-truth mask")


# ------------------------------------------------------------ per-pixel stats
def flow_stats(pred, gt, valid_occ, valid_noc, fg=None,
               outlier_rule: str = "paper") -> Dict[str, Stats]:
    """Sums and counts per region for one flow field.

    pred, gt: [H,W,2] (u, v); valid_occ, valid_noc, fg: [H,W] bool (fg may be None).
    Returns {"all"|"noc"|"occ"|"fg"|"bg": (sum_err, n_outliers, n_pixels)};
    "fg"/"bg" only when fg is given.
    """
    pred = np.asarray(pred, np.float64)
    gt = np.asarray(gt, np.float64)
    if gt.ndim != 3 or gt.shape[-1] != 2:
        raise ShapeError(f"gt must be a flow [H,W,2], got shape {gt.shape}")
    if pred.shape != gt.shape:
        raise ShapeError(f"pred has shape {pred.shape}, gt has shape {gt.shape}")
    hw = gt.shape[:2]
    regions = _regions(_mask("valid_occ", valid_occ, hw), _mask("valid_noc", valid_noc, hw))
    _check_finite("pred", pred, regions["all"])
    if fg is not None:
        fgm = _mask("fg", fg, hw)
        regions["fg"] = regions["all"] & fgm
        regions["bg"] = regions["all"] & ~fgm
    err = np.sqrt(((pred - gt) ** 2).sum(-1))
    out = _outliers(err, np.sqrt((gt ** 2).sum(-1)), outlier_rule)
    return {k: _region_stats(err, out, r) for k, r in regions.items()}


def disparity_stats(pred, gt, valid_occ, valid_noc,
                    outlier_rule: str = "paper") -> Dict[str, Stats]:
    """Sums and counts per region for one disparity map.

    pred, gt: [H,W] disparity in px; valid_occ, valid_noc: [H,W] bool.
    Returns {"all"|"noc"|"occ": (sum_err, n_outliers, n_pixels)}.
    """
    pred = np.asarray(pred, np.float64)
    gt = np.asarray(gt, np.float64)
    if gt.ndim == 3 and gt.shape[-1] == 1:
        gt = gt[..., 0]
    if pred.ndim == 3 and pred.shape[-1] == 1:
        pred = pred[..., 0]
    if gt.ndim != 2:
        raise ShapeError(f"gt must be a disparity [H,W], got shape {gt.shape}")
    if pred.shape != gt.shape:
        raise ShapeError(f"pred has shape {pred.shape}, gt has shape {gt.shape}")
    regions = _regions(_mask("valid_occ", valid_occ, gt.shape),
                       _mask("valid_noc", valid_noc, gt.shape))
    _check_finite("pred", pred, regions["all"])
    # Invalid GT may be inf (Middlebury) or 0 (KITTI): neutralise it off the mask.
    gt = np.where(regions["all"], gt, 0.0)
    err = np.abs(pred - gt)
    out = _outliers(err, np.abs(gt), outlier_rule)
    return {k: _region_stats(err, out, r) for k, r in regions.items()}


def _stats_to_metrics(stats: Dict[str, Stats], kind: str) -> Dict[str, Optional[float]]:
    """Region stats -> the public keys (EPE in px, Fl/D1 in percent, None if empty)."""
    table = _FLOW_REGIONS if kind == "flow" else _STEREO_REGIONS
    keys = FLOW_KEYS if kind == "flow" else STEREO_KEYS
    result: Dict[str, Optional[float]] = {k: None for k in keys}
    for region, (epe_key, out_key) in table.items():
        s_err, n_out, n = stats.get(region, (0.0, 0, 0))
        if n == 0:
            continue
        if epe_key:
            result[epe_key] = s_err / n
        if out_key:
            result[out_key] = 100.0 * n_out / n
    return result


def flow_metrics(pred, gt, valid_occ, valid_noc, fg=None,
                 outlier_rule: str = "paper") -> Dict[str, Optional[float]]:
    """One image's flow numbers: pred, gt [H,W,2]; masks [H,W] bool; fg [H,W] bool or None.

    Returns {"EPE-all","EPE-noc","EPE-occ","Fl-all","Fl-noc","Fl-fg","Fl-bg"},
    EPE in px, Fl in percent, None where the region is empty or fg is None.
    """
    return _stats_to_metrics(flow_stats(pred, gt, valid_occ, valid_noc, fg, outlier_rule), "flow")


def disparity_metrics(pred, gt, valid_occ, valid_noc,
                      outlier_rule: str = "paper") -> Dict[str, Optional[float]]:
    """One image's disparity numbers: pred, gt [H,W]; masks [H,W] bool.

    Returns {"EPE-all","EPE-noc","EPE-occ","D1-all","D1-noc"} (EPE px, D1 %).
    """
    return _stats_to_metrics(disparity_stats(pred, gt, valid_occ, valid_noc, outlier_rule),
                             "stereo")


# -------------------------------------------------------------- aggregation
class MetricAccumulator:
    """Combines several images' numbers.

    ``aggregation="pooled"`` sums errors, outliers and pixel counts over all
    images and divides at the end (KITTI 2015 devkit); ``"per_image"`` takes
    the mean of each image's numbers (KITTI 2012 devkit's ``statMean``, and the
    author's deleted evaluator's plain mean); an image where a region is empty
    does not count towards that key's mean.
    """

    def __init__(self, kind: str = "flow", aggregation: str = "pooled",
                 outlier_rule: str = "paper"):
        if kind not in ("flow", "stereo"):
            raise ConfigError(f"kind must be 'flow' or 'stereo', got {kind!r}")
        if aggregation not in AGGREGATIONS:
            raise ConfigError(f"aggregation must be one of {AGGREGATIONS}, got {aggregation!r}")
        if outlier_rule not in OUTLIER_RULES:
            raise ConfigError(f"outlier_rule must be one of {OUTLIER_RULES}, got {outlier_rule!r}")
        self.kind, self.aggregation, self.outlier_rule = kind, aggregation, outlier_rule
        self._pooled: Dict[str, List[float]] = {}
        self._per_image: List[Dict[str, Optional[float]]] = []

    @property
    def count(self) -> int:
        """Number of images added."""
        return len(self._per_image)

    def add(self, pred, gt, valid_occ, valid_noc, fg=None) -> Dict[str, Optional[float]]:
        """Add one image (arguments as flow_metrics / disparity_metrics); returns its numbers."""
        if self.kind == "flow":
            stats = flow_stats(pred, gt, valid_occ, valid_noc, fg, self.outlier_rule)
        else:
            stats = disparity_stats(pred, gt, valid_occ, valid_noc, self.outlier_rule)
        for region, values in stats.items():
            acc = self._pooled.setdefault(region, [0.0, 0, 0])
            for i, v in enumerate(values):
                acc[i] += v
        numbers = _stats_to_metrics(stats, self.kind)
        self._per_image.append(numbers)
        return numbers

    def result(self) -> Dict[str, Optional[float]]:
        """The aggregated numbers in the public keys (None where nothing was measured)."""
        if self.aggregation == "pooled":
            return _stats_to_metrics({k: tuple(v) for k, v in self._pooled.items()}, self.kind)
        keys = FLOW_KEYS if self.kind == "flow" else STEREO_KEYS
        out: Dict[str, Optional[float]] = {}
        for k in keys:
            vals = [m[k] for m in self._per_image if m[k] is not None]
            out[k] = float(np.mean(vals)) if vals else None
        return out

    def per_image(self) -> List[Dict[str, Optional[float]]]:
        """Each added image's own numbers, in order."""
        return list(self._per_image)
