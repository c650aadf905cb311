"""The evaluation loop: a predictor or a model over KITTI-style samples, flow and stereo metrics."""
from __future__ import annotations

import time
from typing import Callable, Dict, Iterable, Optional

import numpy as np

from flow2stereo_tf.config import EvalConfig
from flow2stereo_tf.errors import DataError
from flow2stereo_tf.evaluation.metrics import FLOW_KEYS, STEREO_KEYS, MetricAccumulator
from flow2stereo_tf.serving.predict import predict_flow
from flow2stereo_tf.views import disparity_from_flow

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
    stereo = d = max(-u, 0) (``views.disparity_from_flow``) of stereo_fn(left_t, right_t)
             against ``disp_gt``
    (``stereo_fn="same"`` reuses flow_fn; None skips stereo).
    config_eval: an EvalConfig (aggregation, outlier_rule; sizes are only
    recorded here, predict_fn does the resizing).  Images are uint8 [H,W,3].
    Returns {"flow": {...}, "stereo": {...}, "protocol": {...}} (JSON-able).
    """
    cfg = config_eval if config_eval is not None else EvalConfig()
    if stereo_fn == "same":
        stereo_fn = flow_fn
    flow_acc = MetricAccumulator("flow", cfg.aggregation, cfg.outlier_rule)
    stereo_acc = MetricAccumulator("stereo", cfg.aggregation, cfg.outlier_rule)
    samples = list(samples)
    if not samples:
        raise DataError(f"no evaluation samples{' for ' + dataset if dataset else ''}")
    start = time.perf_counter()
    for sample in progress_bar(samples, progress, dataset or "eval"):
        d = sample.load()
        if flow_fn is not None and d.get("flow_gt") is not None \
                and d.get("image_3") is not None:
            flow = flow_fn(d["image_1"], d["image_3"])
            flow_acc.add(flow, d["flow_gt"], d["flow_valid_occ"], d["flow_valid_noc"],
                         d.get("fg_mask"))
        if stereo_fn is not None and d.get("disp_gt") is not None \
                and d.get("image_2") is not None:
            flow_lr = np.asarray(stereo_fn(d["image_1"], d["image_2"]))
            disparity = disparity_from_flow(flow_lr).numpy()[..., 0]
            stereo_acc.add(disparity, d["disp_gt"], d["disp_valid_occ"], d["disp_valid_noc"])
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


def model_flow_fn(model, config_eval=None) -> FlowFn:
    """``(image1, image2) -> flow [H,W,2]`` of a Keras flow model with the paper's test-time
    resizing: ``flow2stereo_tf.predict_flow`` at config_eval's height x width (0 = native
    padded to 64) with its resize_method, the flow back at the original size, u, v rescaled."""
    cfg = config_eval if config_eval is not None else EvalConfig()

    def fn(image1, image2):
        return predict_flow(model, image1, image2, height=cfg.height, width=cfg.width,
                            resize_method=cfg.resize_method)
    return fn


def evaluate_model(model, samples: Iterable, config_eval=None, progress: bool = True,
                   dataset: str = "", predictor: str = "model") -> dict:
    """Evaluate a Keras flow model with the paper's test-time resizing.

    The predictions are :func:`model_flow_fn`'s.  Same JSON as :func:`evaluate_predictor`.
    """
    cfg = config_eval if config_eval is not None else EvalConfig()
    fn = model_flow_fn(model, cfg)
    size = [cfg.height, cfg.width] if cfg.height and cfg.width else "native, padded to 64"
    return evaluate_predictor(fn, samples, cfg, dataset=dataset, progress=progress,
                              predictor=predictor, inference_size=size)


def progress_bar(items, enabled: bool, desc: str):
    if not enabled:
        return items
    from tqdm import tqdm
    return tqdm(items, desc=desc, unit="img", dynamic_ncols=True)
