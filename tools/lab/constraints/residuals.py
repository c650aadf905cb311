"""Confident pixels per pair kind, and the residuals of L_q and L_t (recomputed as
losses/geometric.py defines them, and checked against it)."""
from __future__ import annotations

from typing import Dict, List, Optional

import numpy as np
import tensorflow as tf

from flow2stereo_tf.losses import geometric_terms
from flow2stereo_tf.ops.warp import warp
from flow2stereo_tf.views import PAIRS, SQUARE_CORNERS, pair_kind
from tools.lab.constraints.gradients import KINDS

PERCENTILES = (50, 90, 99)


def confident_counts(teacher_masks, exact_fb, valid) -> Dict[str, Dict[str, float]]:
    out = {}
    for kind in KINDS:
        pairs = [p for p in PAIRS if pair_kind(p) == kind]
        t = np.concatenate([teacher_masks[p].ravel() for p in pairs]) > 0.5
        e = np.concatenate([exact_fb[p].ravel() for p in pairs]) > 0.5
        v = np.concatenate([valid[p].ravel() for p in pairs]) > 0.5
        out[kind] = {"pixels": int(t.size), "teacher": int(t.sum()), "exact_fb": int(e.sum()),
                     "visible": int(v.sum()), "teacher_and_visible": int((t & v).sum())}
    return out


def confident_shares(counts: List[Dict]) -> Dict[str, Dict[str, Optional[float]]]:
    out = {}
    for kind in KINDS:
        c = {k: sum(s[kind][k] for s in counts) for k in counts[0][kind]}
        both = c["teacher_and_visible"]
        out[kind] = {
            "teacher_confident": c["teacher"] / c["pixels"],
            "exact_visible": c["visible"] / c["pixels"],
            "exact_maps_confident": c["exact_fb"] / c["pixels"],
            "visible_given_teacher_confident": both / c["teacher"] if c["teacher"] else None,
            "teacher_confident_given_visible": both / c["visible"] if c["visible"] else None,
        }
    return out


def residuals(flows, masks):
    """Per-corner residuals [B,H,W,2] and masks [B,H,W,1] of L_q and L_t (losses/geometric.py)."""
    f = {p: tf.constant(flows[p], tf.float32) for p in PAIRS}
    quad, tri = {}, {}
    for a, b, c, d in SQUARE_CORNERS:
        bd, cd = warp(f[(b, d)], f[(a, b)]).numpy(), warp(f[(c, d)], f[(a, c)]).numpy()
        ab, ac, ad = flows[(a, b)], flows[(a, c)], flows[(a, d)]
        m_ab, m_ac, m_ad = masks[(a, b)], masks[(a, c)], masks[(a, d)]
        u, v = (lambda x: x[..., 0:1]), (lambda x: x[..., 1:2])
        quad[a] = (np.concatenate([u(ab) + u(bd) - u(ac) - u(cd), v(bd) - v(ac)], -1), m_ab * m_ac * m_ad)
        tri[((a, d), b)] = (np.concatenate([u(ad) - u(bd) - u(ab), v(ad) - v(bd)], -1), m_ab * m_ad)
        tri[((a, d), c)] = (np.concatenate([u(ad) - u(cd) - u(ac), v(ad) - v(ac)], -1), m_ac * m_ad)
    return {"quadrilateral": quad, "triangle": tri}


def residual_values(flows, masks, cfg):
    """{family: |r| of the masked components}, and the largest |recomputed - geometric_terms|."""
    eps, q = cfg.loss.robust_epsilon, cfg.loss.robust_q
    res = residuals(flows, masks)
    ref = geometric_terms({p: tf.constant(flows[p]) for p in PAIRS},
                          {p: tf.constant(masks[p]) for p in PAIRS}, True, True, eps, q)
    values, worst = {}, 0.0
    for family, terms in res.items():
        parts = []
        for key, (r, m) in terms.items():
            term = float(np.sum((np.abs(r) + eps) ** q * m) / (2.0 * np.sum(m) + 1e-6))
            worst = max(worst, abs(term - float(ref[family][key])))
            parts.append(np.abs(r)[np.broadcast_to(m, r.shape) > 0.5])
        values[family] = np.concatenate(parts)
    return values, worst


def residual_stats(values: List[np.ndarray], cfg) -> Dict[str, float]:
    x = np.concatenate(values).astype(np.float64)
    eps, q = cfg.loss.robust_epsilon, cfg.loss.robust_q
    if x.size == 0:
        return {"components": 0}
    out = {f"p{k}": float(np.percentile(x, k)) for k in PERCENTILES}
    out.update(mean_abs=float(x.mean()), mean_psi=float(np.mean((x + eps) ** q)), components=int(x.size))
    return out
