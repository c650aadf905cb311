"""L_p, L_q, L_t and their gradients with respect to the 12 flows, at one point under one mask
source: norms per pair kind and cosines to the direction of the exact maps."""
from __future__ import annotations

from typing import Dict, Optional

import numpy as np
import tensorflow as tf

from flow2stereo_tf.config import Config
from flow2stereo_tf.losses import geometric_losses, photometric_loss
from flow2stereo_tf.views import PAIRS, pair_kind

KINDS = ("stereo", "flow", "cross")
POINTS = ("teacher", "zero", "exact")
MASK_SOURCES = ("teacher", "own", "exact")
TERMS = ("photometric", "quadrilateral_sum", "quadrilateral_mean", "triangle_sum", "triangle_mean")
PAPER_WEIGHTS = {"photometric": 1.0, "quadrilateral": 0.1, "triangle": 0.2}


def constraint_losses(images, flows, masks, cfg: Config, photometric_masks: bool):
    """L_p and L_q / L_t with both reductions; flows / masks keyed "i_j"."""
    flows = {(i, j): flows[f"{i}_{j}"] for (i, j) in PAIRS}
    masks = {(i, j): masks[f"{i}_{j}"] for (i, j) in PAIRS}
    loss = cfg.loss
    eps, q = loss.robust_epsilon, loss.robust_q
    out = {"photometric": photometric_loss(images, flows, masks if photometric_masks else None,
                                           loss.photometric, loss.census_max_distance, eps, q)}
    for reduction in ("sum", "mean"):
        g = geometric_losses(flows, masks, True, True, eps, q, reduction)
        out[f"quadrilateral_{reduction}"] = g["quadrilateral"]
        out[f"triangle_{reduction}"] = g["triangle"]
    return out


def _weight(term: str) -> float:
    return PAPER_WEIGHTS[term.split("_")[0]]


def _norms(grads: Dict[tuple, np.ndarray]) -> Dict[str, float]:
    sq = {p: float(np.sum(np.square(grads[p], dtype=np.float64))) for p in PAIRS}
    out = {"overall": float(np.sqrt(sum(sq.values())))}
    for kind in KINDS:
        out[kind] = float(np.sqrt(sum(v for p, v in sq.items() if pair_kind(p) == kind)))
    return out


def _cosines(grads, direction, valid) -> Dict[str, Optional[float]]:
    """cos(-g, w_exact - w) on the valid pixels, overall and per kind (None where undefined)."""
    def cos(pairs):
        dot = gg = dd = 0.0
        for p in pairs:
            m = valid[p]
            g, d = (grads[p] * m).astype(np.float64), (direction[p] * m).astype(np.float64)
            dot, gg, dd = dot - float(np.sum(g * d)), gg + float(np.sum(g * g)), dd + float(np.sum(d * d))
        if gg <= 0.0 or dd <= 1e-12:
            return None
        return dot / np.sqrt(gg * dd)

    out = {"overall": cos(PAIRS)}
    out.update({kind: cos([p for p in PAIRS if pair_kind(p) == kind]) for kind in KINDS})
    return out


def gradient_report(images, flows, masks, direction, valid, cfg, photometric_masks):
    """Loss values and per-term gradient norms / cosines at one point under one mask source.

    The 12 flows (the model's full-resolution outputs, zero or the exact maps) are tf.Variables;
    the masks are constants (no gradient, as in training).  Eager: one call traces nothing.
    """
    variables = {f"{i}_{j}": tf.Variable(flows[(i, j)], dtype=tf.float32) for (i, j) in PAIRS}
    masks = {f"{i}_{j}": tf.constant(masks[(i, j)]) for (i, j) in PAIRS}
    with tf.GradientTape(persistent=True) as tape:
        values = constraint_losses(images, variables, masks, cfg, photometric_masks)
        weighted = {term: _weight(term) * values[term] for term in TERMS}
    grads = {term: tape.gradient(weighted[term], variables,
                                 unconnected_gradients=tf.UnconnectedGradients.ZERO)
             for term in TERMS}
    del tape
    losses = {k: float(v) for k, v in values.items()}
    for r in ("sum", "mean"):
        losses[f"total_{r}"] = (losses["photometric"] + PAPER_WEIGHTS["quadrilateral"]
                                * losses[f"quadrilateral_{r}"] + PAPER_WEIGHTS["triangle"]
                                * losses[f"triangle_{r}"])
    report = {}
    for term in TERMS:
        g = {(i, j): grads[term][f"{i}_{j}"].numpy() for (i, j) in PAIRS}
        report[term] = {"norm": _norms(g), "cos_to_exact": _cosines(g, direction, valid)}
    p_norm = report["photometric"]["norm"]
    ratios = {term: {k: (report[term]["norm"][k] / p_norm[k] if p_norm[k] > 0 else None)
                     for k in p_norm} for term in TERMS[1:]}
    return losses, {"terms": report, "ratio_to_photometric": ratios}
