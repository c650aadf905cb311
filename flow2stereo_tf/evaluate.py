"""KITTI-style metrics for optical flow and disparity, and the evaluation loop.

Definitions (see docs/protocol.md for the full protocol):

* ``all`` = the ``occ`` ground-truth mask (every pixel with ground truth),
  ``noc`` = the ``noc`` mask (inside ``all``), ``occ`` = ``all`` minus ``noc``
  (the author's evaluator: ``clamp(mask_occ - mask_noc, 0)``).
* EPE = mean end-point error ``||pred - gt||`` (flow) or ``|pred - gt|``
  (disparity) over a region.
* Fl / D1 = percentage of outliers in a region.  ``outlier_rule="paper"``:
  error > 3 px **and** error / |gt| > 5 % (the KITTI 2015 devkit and the TF1
  ``compute_Fl``); ``"absolute"``: error > 3 px (KITTI 2012's official rule).
* Fl-fg / Fl-bg split ``all`` with the KITTI 2015 object map.

Keys a dataset cannot provide (no object map, an empty region) are ``None``.
"""
from __future__ import annotations

import time
from typing import Callable, Dict, Iterable, List, Optional, Tuple

import numpy as np

from .errors import ConfigError, DataError, ShapeError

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


# --------------------------------------------------------- evaluation loops
FlowFn = Callable[[np.ndarray, np.ndarray], np.ndarray]


def _empty(kind: str) -> Dict[str, None]:
    return {k: None for k in (FLOW_KEYS if kind == "flow" else STEREO_KEYS)}


def evaluate_predictor(flow_fn: Optional[FlowFn], samples: Iterable, config_eval=None,
                       stereo_fn: Optional[FlowFn] = "same", dataset: str = "",
                       progress: bool = True, predictor: str = "",
                       inference_size=None) -> dict:
    """Evaluate any ``fn(image1, image2) -> flow [H,W,2]`` on EvalSamples.

    flow   = flow_fn(left_t, left_t1) against ``flow_gt`` (skipped if flow_fn is None);
    stereo = d = max(-u, 0) of stereo_fn(left_t, right_t) against ``disp_gt``
    (``stereo_fn="same"`` reuses flow_fn; None skips stereo).
    config_eval: an EvalConfig (aggregation, outlier_rule; sizes are only
    recorded here, predict_fn does the resizing).  Images are uint8 [H,W,3].
    Returns {"flow": {...}, "stereo": {...}, "protocol": {...}} (JSON-able).
    """
    from .config import EvalConfig
    cfg = config_eval if config_eval is not None else EvalConfig()
    if stereo_fn == "same":
        stereo_fn = flow_fn
    flow_acc = MetricAccumulator("flow", cfg.aggregation, cfg.outlier_rule)
    stereo_acc = MetricAccumulator("stereo", cfg.aggregation, cfg.outlier_rule)
    samples = list(samples)
    if not samples:
        raise DataError(f"no evaluation samples{' for ' + dataset if dataset else ''}")
    start = time.perf_counter()
    for sample in _progress(samples, progress, dataset or "eval"):
        d = sample.load()
        if flow_fn is not None and d.get("flow_gt") is not None \
                and d.get("image_left_t1") is not None:
            flow = flow_fn(d["image_left_t"], d["image_left_t1"])
            flow_acc.add(flow, d["flow_gt"], d["flow_valid_occ"], d["flow_valid_noc"],
                         d.get("fg_mask"))
        if stereo_fn is not None and d.get("disp_gt") is not None \
                and d.get("image_right_t") is not None:
            flow_lr = np.asarray(stereo_fn(d["image_left_t"], d["image_right_t"]))
            # d = max(-u, 0): a rectified pair has d >= 0 (as predict_disparity).
            stereo_acc.add(np.maximum(-flow_lr[..., 0], 0.0), d["disp_gt"], d["disp_valid_occ"],
                           d["disp_valid_noc"])
    seconds = time.perf_counter() - start
    protocol = {
        "dataset": dataset, "predictor": predictor, "num_images": len(samples),
        "num_flow_images": flow_acc.count, "num_stereo_images": stereo_acc.count,
        "inference_size": (list(inference_size) if isinstance(inference_size, (tuple, list))
                           else inference_size or "native"),
        "resize_method": cfg.resize_method if inference_size else "none",
        "aggregation": cfg.aggregation, "outlier_rule": cfg.outlier_rule,
        "flow": "left_t -> left_t+1", "stereo": "d = max(-u, 0) of left_t -> right_t",
        "seconds": round(seconds, 3),
    }
    return {"flow": flow_acc.result() if flow_acc.count else _empty("flow"),
            "stereo": stereo_acc.result() if stereo_acc.count else _empty("stereo"),
            "protocol": protocol}


def evaluate_model(model, samples: Iterable, config_eval=None, progress: bool = True,
                   dataset: str = "", predictor: str = "model") -> dict:
    """Evaluate a Keras flow model with the paper's test-time resizing.

    Images go through ``flow2stereo_tf.predict_flow`` at config_eval's
    height x width (0 = native padded to 64) with its resize_method; the flow
    comes back at the original size with u, v rescaled.  Same JSON as
    :func:`evaluate_predictor`.
    """
    from .config import EvalConfig
    from .predict import predict_flow
    cfg = config_eval if config_eval is not None else EvalConfig()

    def fn(image1, image2):
        return predict_flow(model, image1, image2, height=cfg.height, width=cfg.width,
                            resize_method=cfg.resize_method)

    size = [cfg.height, cfg.width] if cfg.height and cfg.width else "native, padded to 64"
    return evaluate_predictor(fn, samples, cfg, dataset=dataset, progress=progress,
                              predictor=predictor, inference_size=size)


def _progress(items, enabled: bool, desc: str):
    if not enabled:
        return items
    from tqdm import tqdm
    return tqdm(items, desc=desc, unit="img", dynamic_ncols=True)


# Real data (Middlebury Motorcycle) lives in evaluate_data; re-exported here.
from .evaluate_data import ArraySample, motorcycle_sample  # noqa: E402,F401
