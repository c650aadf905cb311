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
# (a loaded sample, "flow" or "stereo") -> the flow [H, W, 2] of its left t -> left t+1 pair
# (flow) or of its left -> right pair (stereo), or None to skip that map of this sample.
SamplePredictor = Callable[[dict, str], Optional[np.ndarray]]
# The images of each map: the sample's keys (views.VIEWS) of its two frames.
PAIR_IMAGES = {"flow": ("image_1", "image_3"), "stereo": ("image_1", "image_2")}


def _empty(kind: str) -> Dict[str, None]:
    return {k: None for k in (FLOW_KEYS if kind == "flow" else STEREO_KEYS)}


def pair_predictor(flow_fn: Optional[FlowFn], stereo_fn: Optional[FlowFn] = "same") -> SamplePredictor:
    """The :data:`SamplePredictor` of functions of two images: ``flow_fn(left_t, left_t1)`` and
    ``stereo_fn(left_t, right_t)`` (``"same"``: flow_fn; None skips that map)."""
    fns = {"flow": flow_fn, "stereo": flow_fn if stereo_fn == "same" else stereo_fn}

    def predict(sample: dict, kind: str) -> Optional[np.ndarray]:
        fn = fns[kind]
        return None if fn is None else fn(*(sample[k] for k in PAIR_IMAGES[kind]))
    return predict


def evaluate_samples(predict: SamplePredictor, samples: Iterable, config_eval=None,
                     dataset: str = "", progress: bool = True, label: str = "",
                     inference_size=None) -> dict:
    """Evaluate a per-sample predictor (:data:`SamplePredictor`) on EvalSamples.

    flow   = predict(sample, "flow") against ``flow_gt``;
    stereo = d = max(-u, 0) (``views.disparity_from_flow``) of predict(sample, "stereo")
             against ``disp_gt``
    (each only where the sample has that ground truth and its two images, and the predictor
    does not return None).  ``label`` names the predictor in the protocol's "predictor".
    config_eval: an EvalConfig (aggregation, outlier_rule; sizes are only recorded here, the
    predictor does the resizing).  Images are uint8 [H,W,3].
    Returns {"flow": {...}, "stereo": {...}, "protocol": {...}} (JSON-able).
    """
    cfg = config_eval if config_eval is not None else EvalConfig()
    flow_acc = MetricAccumulator("flow", cfg.aggregation, cfg.outlier_rule)
    stereo_acc = MetricAccumulator("stereo", cfg.aggregation, cfg.outlier_rule)
    samples = list(samples)
    if not samples:
        raise DataError(f"no evaluation samples{' for ' + dataset if dataset else ''}")
    start = time.perf_counter()
    for sample in progress_bar(samples, progress, dataset or "eval"):
        d = sample.load()
        flow = _predicted(predict, d, "flow", "flow_gt")
        if flow is not None:
            flow_acc.add(flow, d["flow_gt"], d["flow_valid_occ"], d["flow_valid_noc"],
                         d.get("fg_mask"))
        flow_lr = _predicted(predict, d, "stereo", "disp_gt")
        if flow_lr is not None:
            disparity = disparity_from_flow(np.asarray(flow_lr)).numpy()[..., 0]
            stereo_acc.add(disparity, d["disp_gt"], d["disp_valid_occ"], d["disp_valid_noc"])
    seconds = time.perf_counter() - start
    protocol = {
        "dataset": dataset, "predictor": label, "num_images": len(samples),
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


def _predicted(predict: SamplePredictor, d: dict, kind: str, gt_key: str) -> Optional[np.ndarray]:
    """The prediction of ``kind`` for the loaded sample ``d``, or None where it has no ground
    truth or image for it."""
    if d.get(gt_key) is None or any(d.get(k) is None for k in PAIR_IMAGES[kind]):
        return None
    return predict(d, kind)


def evaluate_predictor(flow_fn: Optional[FlowFn], samples: Iterable, config_eval=None,
                       stereo_fn: Optional[FlowFn] = "same", dataset: str = "",
                       progress: bool = True, label: str = "",
                       inference_size=None) -> dict:
    """Evaluate any ``fn(image1, image2) -> flow [H,W,2]`` on EvalSamples: flow_fn on
    (left_t, left_t1), stereo_fn on (left_t, right_t) (``"same"`` reuses flow_fn; None skips
    that map).  Same JSON as :func:`evaluate_samples`."""
    return evaluate_samples(pair_predictor(flow_fn, stereo_fn), samples, config_eval,
                            dataset=dataset, progress=progress, label=label,
                            inference_size=inference_size)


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
                   dataset: str = "", label: str = "model") -> dict:
    """Evaluate a Keras flow model with the paper's test-time resizing.

    The predictions are :func:`model_flow_fn`'s.  Same JSON as :func:`evaluate_predictor`.
    """
    cfg = config_eval if config_eval is not None else EvalConfig()
    fn = model_flow_fn(model, cfg)
    size = [cfg.height, cfg.width] if cfg.height and cfg.width else "native, padded to 64"
    return evaluate_predictor(fn, samples, cfg, dataset=dataset, progress=progress,
                              label=label, inference_size=size)


def progress_bar(items, enabled: bool, desc: str):
    if not enabled:
        return items
    from tqdm import tqdm
    return tqdm(items, desc=desc, unit="img", dynamic_ncols=True)
