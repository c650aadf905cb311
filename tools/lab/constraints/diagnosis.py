"""Where the geometric constraints pull a stage-1 teacher: the report of
``tools/experiments/diagnose_constraints.py`` (gradients, confident pixels, residuals, losses at the
teacher's, zero and the exact maps)."""
from __future__ import annotations

import os
import tempfile
from typing import List

import numpy as np
import tensorflow as tf

from flow2stereo_tf.demo.logger import logger
from flow2stereo_tf.errors import DataError
from flow2stereo_tf.losses import confidence_masks
from flow2stereo_tf.views import PAIRS, VIEWS, pair_kind
from tools.lab.checkpoints import checkpoint_config, checkpoint_step, load_teacher
from tools.lab.constraints.gradients import (
    MASK_SOURCES,
    PAPER_WEIGHTS,
    POINTS,
    constraint_losses,
    gradient_report,
)
from tools.lab.constraints.residuals import (
    confident_counts,
    confident_shares,
    residual_stats,
    residual_values,
)
from tools.lab.constraints.samples import load_samples, one_surface, teacher_flows

log = logger("diagnose")


def _mean_tree(items: List):
    first = items[0]
    if isinstance(first, dict):
        return {k: _mean_tree([it[k] for it in items]) for k in first}
    if first is None or any(it is None for it in items):
        vals = [it for it in items if it is not None]
        return float(np.mean(vals)) if vals else None
    if isinstance(first, (int, float)):
        return float(np.mean(items))
    return first


def diagnose(checkpoint: str, world: str, samples: int = 4, photometric_masks: str = "phase",
             mask_sources=MASK_SOURCES):
    mask_sources = tuple(mask_sources)
    unknown = [m for m in mask_sources if m not in MASK_SOURCES]
    if unknown or not mask_sources:
        raise ValueError(f"mask sources must be among {MASK_SOURCES}, got {mask_sources}")
    cfg, dropped = checkpoint_config(checkpoint)
    step = checkpoint_step(checkpoint)
    if photometric_masks == "phase":
        use_pm = bool(cfg.loss.use_occlusion and (step is None or step >= cfg.train.no_occlusion_steps))
    else:
        use_pm = photometric_masks == "on"
    # The scratch folder (only for a config with unknown keys) lives until the report is done:
    # a TF2 restore may be deferred to the first call.
    scratch = tempfile.TemporaryDirectory(prefix="diagnose_constraints_")
    try:
        model = load_teacher(checkpoint, cfg, dropped, os.path.join(scratch.name, "run"))
        return _diagnose(model, cfg, dropped, step, use_pm, checkpoint, world, samples, mask_sources)
    finally:
        scratch.cleanup()


def _diagnose(model, cfg, dropped, step, use_pm, checkpoint, world, samples, mask_sources):
    a1, a2 = cfg.loss.occ_alpha1, cfg.loss.occ_alpha2
    data = load_samples(world, samples)
    if not data:
        raise DataError(f"no samples in {world}")
    per_sample, counts, worst = [], [], 0.0
    res_pool = {k: {"quadrilateral": [], "triangle": []}
                for k in ("teacher_flows", "exact_flows", "exact_flows_exact_masks")}
    for s in data:
        images, exact, valid = s["images"], s["exact"], s["valid"]
        images_t = {v: tf.constant(images[v]) for v in VIEWS}
        points = {"teacher": teacher_flows(model, images),
                  "zero": {p: np.zeros_like(exact[p]) for p in PAIRS}, "exact": exact}

        def fb(flows):
            m = confidence_masks({p: tf.constant(flows[p]) for p in PAIRS}, a1, a2)
            return {p: m[p].numpy().astype(np.float32) for p in PAIRS}

        teacher_m, exact_fb = fb(points["teacher"]), fb(exact)
        surface = one_surface(exact)
        visible = {p: exact_fb[p] * valid[p] for p in PAIRS}
        fixed = {"teacher": teacher_m, "exact": {p: visible[p] * surface[p] for p in PAIRS}}
        grads, losses = {}, {}
        for point, flows in points.items():
            direction = {p: exact[p] - flows[p] for p in PAIRS}
            grads[point], losses[point] = {}, {}
            for source in mask_sources:
                masks = fixed.get(source) if source != "own" else fb(flows)
                losses[point][source], grads[point][source] = gradient_report(
                    images_t, flows, masks, direction, valid, cfg, use_pm)
        # The exact maps' losses under fb x visibility alone (sampling across depth edges kept).
        values = constraint_losses(images_t, {f"{i}_{j}": tf.constant(exact[(i, j)]) for (i, j) in PAIRS},
                         {f"{i}_{j}": tf.constant(visible[(i, j)]) for (i, j) in PAIRS}, cfg, use_pm)
        exact_visible_losses = {k: float(v) for k, v in values.items()}
        counts.append(confident_counts(teacher_m, exact_fb, valid))
        one_surface_share = float(np.mean([surface[p].mean() for p in PAIRS if pair_kind(p) != "cross"]))
        for key, flows, masks in (("teacher_flows", points["teacher"], teacher_m),
                                  ("exact_flows", exact, teacher_m),
                                  ("exact_flows_exact_masks", exact, fixed["exact"])):
            values, w = residual_values(flows, masks, cfg)
            worst = max(worst, w)
            for family in values:
                res_pool[key][family].append(values[family])
        per_sample.append({"name": s["name"], "losses": losses, "gradients": grads,
                           "exact_maps_fb_visible_losses": exact_visible_losses,
                           "one_surface_share_of_first_legs": one_surface_share,
                           "nonfinite_exact_pixels": s["nonfinite_exact_pixels"]})
        log(f"sample {s['name']} done")

    psi0 = cfg.loss.robust_epsilon ** cfg.loss.robust_q
    return {
        "checkpoint": os.path.abspath(checkpoint), "checkpoint_step": step,
        "config_keys_unknown_here": dropped,
        "world": os.path.abspath(world), "sample_source": data[0]["source"],
        "samples": [s["name"] for s in data], "image_size": list(data[0]["images"][1].shape[1:3]),
        "settings": {"occ_alpha1": a1, "occ_alpha2": a2, "photometric": cfg.loss.photometric,
                     "robust_epsilon": cfg.loss.robust_epsilon, "robust_q": cfg.loss.robust_q,
                     "photometric_masks": use_pm, "weights": PAPER_WEIGHTS,
                     "points": list(POINTS), "mask_sources": list(mask_sources),
                     "one_surface_threshold_px": 0.5},
        "floors": {"psi0": psi0, "quadrilateral_sum": 4 * psi0, "triangle_sum": 8 * psi0,
                   "quadrilateral_mean": psi0, "triangle_mean": psi0},
        "gradients": _mean_tree([s["gradients"] for s in per_sample]),
        "exact_maps_fb_visible_losses": _mean_tree([s["exact_maps_fb_visible_losses"] for s in per_sample]),
        "one_surface_share_of_first_legs": _mean_tree([s["one_surface_share_of_first_legs"]
                                                       for s in per_sample]),
        "losses": _mean_tree([s["losses"] for s in per_sample]),
        "confident_share": confident_shares(counts),
        "residuals": {"masks": "teacher (exact_flows_exact_masks: exact fb x visibility)",
                      **{k: {f: residual_stats(v, cfg) for f, v in fam.items()}
                         for k, fam in res_pool.items()},
                      "recomputed_vs_geometric_terms_max_abs_diff": worst},
        "per_sample": per_sample,
    }
