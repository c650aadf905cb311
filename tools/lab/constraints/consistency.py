"""How much of a teacher's error the geometric constraints can see (``tools/experiments/error_consistency.py``).

rho = RMS(sum_k s_k e_k) / sqrt(sum_k RMS(e_k)^2) per family of L_q / L_t residuals, from the
leg errors e_k = w_k(teacher) - w_k(exact): 1 for independent leg errors, 0 when they cancel.
"""
from __future__ import annotations

import os
import tempfile
from typing import Dict, List

import numpy as np
import tensorflow as tf

from flow2stereo_tf.demo.logger import logger
from flow2stereo_tf.errors import DataError
from flow2stereo_tf.losses import confidence_masks
from flow2stereo_tf.ops.warp import warp
from flow2stereo_tf.views import PAIRS, SQUARE_CORNERS
from tools.lab.checkpoints import checkpoint_config, checkpoint_step, load_teacher
from tools.lab.constraints.samples import load_samples, one_surface, teacher_flows

log = logger("consistency")


FAMILIES = ("quadrilateral", "triangle_via_stereo", "triangle_via_flow")


# Residual components of one corner (a, b, c, d) as (leg, component, sign) lists; legs "ab", "ac",
# "ad" at p, "bd@b" = w_b->d(p + w_a->b), "cd@c" = w_c->d(p + w_a->c) (losses/geometric.py).
TERMS = {
    "quadrilateral": ([("ab", 0, 1), ("bd@b", 0, 1), ("ac", 0, -1), ("cd@c", 0, -1)],
                      [("bd@b", 1, 1), ("ac", 1, -1)]),
    "triangle_via_stereo": ([("ad", 0, 1), ("bd@b", 0, -1), ("ab", 0, -1)],
                            [("ad", 1, 1), ("bd@b", 1, -1)]),
    "triangle_via_flow": ([("ad", 0, 1), ("cd@c", 0, -1), ("ac", 0, -1)],
                          [("ad", 1, 1), ("ac", 1, -1)]),
}


MASK_LEGS = {"quadrilateral": ("ab", "ac", "ad"), "triangle_via_stereo": ("ab", "ad"),
             "triangle_via_flow": ("ac", "ad")}


def corner_legs(flows, corner) -> Dict[str, np.ndarray]:
    """The five legs of a corner, [B,H,W,2] numpy, sampled legs warped at their first leg."""
    a, b, c, d = corner
    f = {p: tf.constant(flows[p], tf.float32) for p in [(a, b), (a, c), (a, d), (b, d), (c, d)]}
    return {"ab": flows[(a, b)], "ac": flows[(a, c)], "ad": flows[(a, d)],
            "bd@b": warp(f[(b, d)], f[(a, b)]).numpy(), "cd@c": warp(f[(c, d)], f[(a, c)]).numpy()}


def _signed_sum(legs, components):
    return sum(s * legs[name][..., k] for name, k, s in components)


def consistency_sums(teacher, exact, masks, exact_ok) -> Dict[str, Dict[str, float]]:
    """Sums of squares (float64) per family over one sample's masked pixels.

    Args:
      teacher, exact: ``{(i, j): [B,H,W,2]}`` numpy, all 12 pairs.
      masks: ``{(i, j): [B,H,W,1]}`` the confidence maps the loss multiplies (teacher's).
      exact_ok: ``{first leg (a, x): [B,H,W,1]}`` where the exact maps are exact (visible and
        one surface) for the corner's legs through x; with ``(a, d)`` for the cross map.
    Returns:
      ``{family: {"pixels", "residual_error_sq", "legs_error_sq", "exact_residual_sq",
      "flow_epe_sum", "flow_pixels", "flow_epe_visible_sum", "flow_visible_pixels"}}``.
    """
    out = {f: dict.fromkeys(("pixels", "residual_error_sq", "legs_error_sq", "exact_residual_sq",
                             "flow_epe_sum", "flow_pixels", "flow_epe_visible_sum",
                             "flow_visible_pixels"), 0.0) for f in FAMILIES}
    for corner in SQUARE_CORNERS:
        a, b, c, d = corner
        lt, le = corner_legs(teacher, corner), corner_legs(exact, corner)
        err = {k: lt[k] - le[k] for k in lt}
        pair_of = {"ab": (a, b), "ac": (a, c), "ad": (a, d)}
        for family, components in TERMS.items():
            m = np.ones_like(masks[(a, b)][..., 0])
            for leg in MASK_LEGS[family]:
                m = m * masks[pair_of[leg]][..., 0] * exact_ok[pair_of[leg]][..., 0]
            sel = m > 0.5
            o = out[family]
            o["pixels"] += float(sel.sum())
            for comp in components:
                r_err = _signed_sum(err, comp)[sel].astype(np.float64)
                o["residual_error_sq"] += float(np.sum(r_err ** 2))
                o["exact_residual_sq"] += float(np.sum(_signed_sum(le, comp)[sel].astype(np.float64) ** 2))
                o["legs_error_sq"] += float(sum(np.sum(err[n][..., k][sel].astype(np.float64) ** 2)
                                                for n, k, _ in comp))
            # The temporal (optical-flow) first leg of the corner: its error on the term's
            # pixels and on every pixel where it is visible (the EPE-noc region).
            epe = np.sqrt(np.sum(err["ac"].astype(np.float64) ** 2, -1))
            seen = exact_ok[(a, c)][..., 0] > 0.5
            o["flow_epe_sum"] += float(np.sum(epe[sel]))
            o["flow_pixels"] += float(sel.sum())
            o["flow_epe_visible_sum"] += float(np.sum(epe[seen]))
            o["flow_visible_pixels"] += float(seen.sum())
    return out


def summarise(sums: List[Dict[str, Dict[str, float]]]) -> Dict[str, Dict[str, float]]:
    """rho and RMS figures per family from the samples' sums (pooled over pixels)."""
    out = {}
    for family in FAMILIES:
        tot = {k: sum(s[family][k] for s in sums) for k in sums[0][family]}
        comps = 2.0 * tot["pixels"]  # u and v residual components per pixel
        if comps == 0:
            out[family] = {"pixels": 0}
            continue
        legs = tot["legs_error_sq"]
        out[family] = {
            "pixels": int(tot["pixels"]),
            "rho": float(np.sqrt(tot["residual_error_sq"] / legs)) if legs > 0 else None,
            "rms_residual_error": float(np.sqrt(tot["residual_error_sq"] / comps)),
            "rms_legs_error_independent": float(np.sqrt(legs / comps)),
            "rms_exact_residual": float(np.sqrt(tot["exact_residual_sq"] / comps)),
            "flow_leg_epe": tot["flow_epe_sum"] / tot["flow_pixels"],
            "flow_leg_epe_visible": tot["flow_epe_visible_sum"] / tot["flow_visible_pixels"],
            # Of the flow legs' summed end-point error on visible pixels, the part on pixels the
            # term constrains at all.
            "flow_error_share_in_mask": (tot["flow_epe_sum"] / tot["flow_epe_visible_sum"]
                                         if tot["flow_epe_visible_sum"] > 0 else None),
        }
    return out


def exact_ok_masks(exact, valid, surface):
    """Where a corner's exact legs are exact: visibility of the first leg times its one-surface
    mask (``samples.one_surface``); the cross map (a, d): its visibility."""
    return {p: valid[p] * surface[p] for p in PAIRS}


def run(checkpoint: str, world: str, samples: int) -> Dict[str, object]:
    cfg, dropped = checkpoint_config(checkpoint)
    scratch = tempfile.TemporaryDirectory(prefix="error_consistency_")
    try:
        model = load_teacher(checkpoint, cfg, dropped, os.path.join(scratch.name, "run"))
        data = load_samples(world, samples)
        if not data:
            raise DataError(f"no samples in {world}")
        sums = []
        for s in data:
            teacher = teacher_flows(model, s["images"])
            m = confidence_masks({p: tf.constant(teacher[p]) for p in PAIRS},
                                 cfg.loss.occ_alpha1, cfg.loss.occ_alpha2)
            masks = {p: m[p].numpy().astype(np.float32) for p in PAIRS}
            ok = exact_ok_masks(s["exact"], s["valid"], one_surface(s["exact"]))
            sums.append(consistency_sums(teacher, s["exact"], masks, ok))
            log(f"sample {s['name']} done")
    finally:
        scratch.cleanup()
    return {"checkpoint": os.path.abspath(checkpoint), "checkpoint_step": checkpoint_step(checkpoint),
            "world": os.path.abspath(world), "samples": [s["name"] for s in data],
            "image_size": list(data[0]["images"][1].shape[1:3]),
            "definition": "rho = RMS(sum_k s_k e_k) / sqrt(sum_k RMS(e_k)^2); 1 = independent leg "
                          "errors, 0 = errors the constraint cannot see",
            "families": summarise(sums)}
