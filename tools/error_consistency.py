#!/usr/bin/env python
"""How much of a teacher's error the geometric constraints can see.

    python tools/error_consistency.py --checkpoint runs/x/teacher [--checkpoint ...] \
        --world runs/x/world [--samples 8] [--json OUT]

L_q and L_t (Eq. 10-11, 13-16) penalise a signed sum of maps, r = sum_k s_k w_k (the sampled legs
w_b->d(p + w_a->b), w_c->d(p + w_a->c) included).  The world's exact maps satisfy every
constraint on pixels where all maps of a square corner are visible and the sampled legs do not
straddle a depth edge, so there the teacher's residual is r_T - r_E = sum_k s_k e_k with the leg
errors e_k = w_k(teacher) - w_k(exact) (a sampled leg sampled at its own first leg's position).
An error the maps share consistently - the same wrong motion in the left and the right flow -
cancels in r and no weight on L_q or L_t can correct it.  Reported per family (quadrilateral,
triangle via the stereo leg, triangle via the flow leg), pooled over corners, components, samples:

    rho = RMS(sum_k s_k e_k) / sqrt(sum_k RMS(e_k)^2)

1 for independent leg errors, 0 when they cancel exactly, above 1 when they reinforce; with the
RMS of the residual error, of each leg's error, of the exact maps' own residual (a check, near 0)
the flow legs' mean end-point error on the same pixels and on all pixels where they are visible,
and the share of the flow legs' summed error that lies on the term's pixels at all.  Pixels: the loss's confidence mask
(the teacher's forward-backward maps, as training uses them) times the exact visibility of the
corner's three first-order maps times the one-surface mask of its two first legs.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from typing import Dict, List

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import numpy as np  # noqa: E402
import tensorflow as tf  # noqa: E402

from flow2stereo_tf.errors import DataError, Flow2StereoError  # noqa: E402
from flow2stereo_tf.losses import confidence_masks  # noqa: E402
from flow2stereo_tf.ops.warp import warp  # noqa: E402
from flow2stereo_tf.views import PAIRS, SQUARE_CORNERS  # noqa: E402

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
    mask (``diagnose_constraints.one_surface``); the cross map (a, d): its visibility."""
    return {p: valid[p] * surface[p] for p in PAIRS}


def run(checkpoint: str, world: str, samples: int) -> Dict[str, object]:
    import diagnose_constraints as dc

    cfg, dropped = dc.checkpoint_config(checkpoint)
    scratch = tempfile.TemporaryDirectory(prefix="error_consistency_")
    try:
        model = dc.load_teacher(checkpoint, cfg, dropped, os.path.join(scratch.name, "run"))
        data = dc.load_samples(world, samples)
        if not data:
            raise DataError(f"no samples in {world}")
        sums = []
        for s in data:
            teacher = dc.teacher_flows(model, s["images"])
            m = confidence_masks({p: tf.constant(teacher[p]) for p in PAIRS},
                                 cfg.loss.occ_alpha1, cfg.loss.occ_alpha2)
            masks = {p: m[p].numpy().astype(np.float32) for p in PAIRS}
            ok = exact_ok_masks(s["exact"], s["valid"], dc.one_surface(s["exact"]))
            sums.append(consistency_sums(teacher, s["exact"], masks, ok))
            print(f"[consistency] sample {s['name']} done", file=sys.stderr, flush=True)
    finally:
        scratch.cleanup()
    return {"checkpoint": os.path.abspath(checkpoint), "checkpoint_step": dc.checkpoint_step(checkpoint),
            "world": os.path.abspath(world), "samples": [s["name"] for s in data],
            "image_size": list(data[0]["images"][1].shape[1:3]),
            "definition": "rho = RMS(sum_k s_k e_k) / sqrt(sum_k RMS(e_k)^2); 1 = independent leg "
                          "errors, 0 = errors the constraint cannot see",
            "families": summarise(sums)}


def format_report(r) -> str:
    lines = [f"checkpoint {r['checkpoint']} (step {r['checkpoint_step']}), {len(r['samples'])} samples "
             f"at {r['image_size']}",
             f"{'family':22s} {'pixels':>8s} {'rho':>6s} {'RMS r_err':>9s} {'RMS indep':>9s} "
             f"{'RMS r_exact':>11s} {'flow EPE':>8s} {'EPE vis':>8s} {'err share':>9s}"]
    for family, s in r["families"].items():
        if not s.get("pixels"):
            lines.append(f"{family:22s} {0:8d}")
            continue
        lines.append(f"{family:22s} {s['pixels']:8d} {s['rho']:6.3f} {s['rms_residual_error']:9.3f} "
                     f"{s['rms_legs_error_independent']:9.3f} {s['rms_exact_residual']:11.3f} "
                     f"{s['flow_leg_epe']:8.3f} {s['flow_leg_epe_visible']:8.3f} "
                     f"{s['flow_error_share_in_mask']:9.3f}")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", required=True, action="append",
                   help="run folder, model folder or checkpoint prefix (repeat for several)")
    p.add_argument("--world", required=True, help="synthetic world folder (world.json)")
    p.add_argument("--samples", type=int, default=8)
    p.add_argument("--json", default=None, help='write {"reports": [one per checkpoint]} here')
    args = p.parse_args(argv)
    if args.samples < 1:
        print("error: --samples must be >= 1", file=sys.stderr)
        return 2
    reports = []
    for checkpoint in args.checkpoint:
        try:
            reports.append(run(checkpoint, args.world, args.samples))
        except (Flow2StereoError, ValueError) as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        print(format_report(reports[-1]))
    if args.json:
        os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump({"reports": reports}, f, indent=1, allow_nan=False)
    return 0


if __name__ == "__main__":
    sys.exit(main())
