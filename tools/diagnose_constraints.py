#!/usr/bin/env python
"""Where the geometric constraints pull a stage-1 teacher: gradients, masks, residuals, losses.

    python tools/diagnose_constraints.py --checkpoint runs/x/teacher --world runs/x/world \
        [--samples 4] [--json OUT]

For the first few 4-view samples of a synthetic world (``correspondences/*.npz``: image_1..4,
flow_I_J, valid_I_J; a world rendered with ``correspondences = none`` has its samples re-rendered
in memory from world.json and checked against its PNG frames) the 12 maps are evaluated at three
points - the checkpoint's full-resolution outputs ("teacher"), zero flow ("zero") and the world's
exact maps ("exact") - and under three mask sources - the teacher's confidence maps ("teacher"),
the confidence maps of the evaluated flows themselves, as training computes them ("own"), and the
confidence maps of the exact maps times exact visibility valid_I_J times "one surface" ("exact":
the bilinear footprint where a constraint samples a map at p + w_a->b does not straddle a depth
edge, see :func:`one_surface`; the losses under fb x visibility alone are reported too). Reported:

1. gradient norms w.r.t. the 12 flows (tf.Variables) of w_p L_p, w_q L_q and w_t L_t (weights 1,
   0.1, 0.2), L_q/L_t with reduction "sum" and "mean", overall and per pair kind, and the cosine
   between each term's descent direction (-gradient) and the direction to the exact maps
   (w_exact - w) on valid pixels (undefined, null, at the exact maps);
2. the share of confident pixels of the teacher per pair kind against the exact-visibility share;
3. |residual| percentiles (50/90/99, every u and v component on the masked pixels, pooled over the
   samples) and the mean psi of the L_q and L_t residuals (Eq. 10-11 / 13-16, recomputed here as
   losses/geometric.py defines them) on the teacher's and the exact maps, under the teacher's masks;
4. L_p, L_q, L_t (sum and mean) at the three points.

Aggregates are means over the samples of the per-sample values (ratios: per sample, then averaged);
residual percentiles pool the pixels of all samples. Everything runs in float32 on the CPU.
"""
from __future__ import annotations

import argparse
import configparser
import glob
import io
import json
import os
import re
import sys
import tempfile
from typing import Dict, List, Optional, Tuple

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")

import numpy as np  # noqa: E402
import tensorflow as tf  # noqa: E402

from flow2stereo_tf.config import Config  # noqa: E402
from flow2stereo_tf.data import synthetic  # noqa: E402
from flow2stereo_tf.data.io import read_image  # noqa: E402
from flow2stereo_tf.errors import ConfigError, DataError, Flow2StereoError  # noqa: E402
from flow2stereo_tf.losses import (  # noqa: E402
    confidence_masks,
    geometric_losses,
    geometric_terms,
    photometric_loss,
)
from flow2stereo_tf.networks import model_io  # noqa: E402
from flow2stereo_tf.networks.all_pairs import forward_all_pairs  # noqa: E402
from flow2stereo_tf.ops.warp import warp  # noqa: E402
from flow2stereo_tf.views import PAIRS, SQUARE_CORNERS, VIEWS, pair_kind  # noqa: E402

KINDS = ("stereo", "flow", "cross")
POINTS = ("teacher", "zero", "exact")
MASK_SOURCES = ("teacher", "own", "exact")
TERMS = ("photometric", "quadrilateral_sum", "quadrilateral_mean", "triangle_sum", "triangle_mean")
PAPER_WEIGHTS = {"photometric": 1.0, "quadrilateral": 0.1, "triangle": 0.2}
PERCENTILES = (50, 90, 99)


# --------------------------------------------------------------------------------------
# Inputs: config, model, samples
# --------------------------------------------------------------------------------------

def _known_keys() -> Dict[str, set]:
    parser = configparser.ConfigParser(interpolation=None)
    parser.optionxform = str
    parser.read_string(Config().to_string())
    return {section: set(parser[section]) for section in parser.sections()}


def lenient_config(ini: str) -> Tuple[Config, List[str]]:
    """Config.from_ini(ini), or, for a config written by a newer checkout, the config of the keys
    this checkout knows (the unknown ``section.key`` names are returned)."""
    try:
        return Config.from_ini(ini), []
    except ConfigError:
        parser = configparser.ConfigParser(interpolation=None)
        parser.optionxform = str
        parser.read(ini, encoding="utf-8")
        known, dropped = _known_keys(), []
        for section in parser.sections():
            for key in list(parser[section]):
                if key not in known.get(section, ()):
                    dropped.append(f"{section}.{key}")
                    parser.remove_option(section, key)
            if section not in known:
                parser.remove_section(section)
        buffer = io.StringIO()
        parser.write(buffer)
        return Config.from_string(buffer.getvalue(), source=ini), dropped


def checkpoint_config(path: str) -> Tuple[Config, List[str]]:
    """The checkpoint's config: DIR/config.ini if present, else the one load_model would use."""
    for folder in (path, os.path.dirname(os.path.abspath(path)),
                   os.path.dirname(os.path.dirname(os.path.abspath(path)))):
        ini = os.path.join(folder, "config.ini")
        if os.path.isfile(ini):
            return lenient_config(ini)
    return Config(), []


def load_teacher(path: str, cfg: Config, dropped: List[str], scratch: str):
    """model_io.load_model(path); a config with keys unknown here is replaced, for loading only,
    by the filtered one in a scratch run folder that links the checkpoint's files."""
    if not dropped:
        return model_io.load_model(path)
    prefix = path if os.path.isfile(path + ".index") else model_io.find_checkpoint_prefix(path)
    if prefix is None:
        return model_io.load_model(path)  # a model folder: load_model says what is wrong
    os.makedirs(os.path.join(scratch, "checkpoints"))
    for name in glob.glob(prefix + ".*"):
        os.symlink(os.path.abspath(name), os.path.join(scratch, "checkpoints", os.path.basename(name)))
    cfg.to_ini(os.path.join(scratch, "config.ini"))
    return model_io.load_model(scratch)


def checkpoint_step(path: str) -> Optional[int]:
    """The training step of the checkpoint load_model picks in ``path`` (None for a model folder)."""
    prefix = path
    if os.path.isdir(path):
        if os.path.isfile(os.path.join(path, model_io.WEIGHTS_FILENAME)):
            return None
        prefix = model_io.find_checkpoint_prefix(path)
    m = re.search(r"ckpt-(\d+)$", prefix or "")
    return int(m.group(1)) if m else None


def _sample_arrays(npz, name: str, source: str) -> Dict[str, object]:
    def image(v):
        img = np.asarray(npz[f"image_{v}"])
        img = img.astype(np.float32) / 255.0 if img.dtype == np.uint8 else img.astype(np.float32)
        return img[None]

    exact, valid, nonfinite = {}, {}, 0
    for (i, j) in PAIRS:
        f = np.asarray(npz[f"flow_{i}_{j}"], np.float32)
        ok = np.isfinite(f).all(-1)
        nonfinite += int((~ok).sum())
        exact[(i, j)] = np.where(ok[..., None], f, 0.0).astype(np.float32)[None]
        seen = np.asarray(npz[f"valid_{i}_{j}"]).astype(bool) & ok
        valid[(i, j)] = seen[None, ..., None].astype(np.float32)
    return {"name": name, "source": source, "images": {v: image(v) for v in VIEWS},
            "exact": exact, "valid": valid, "nonfinite_exact_pixels": nonfinite}


def load_samples(world: str, count: int) -> List[Dict[str, object]]:
    """The first ``count`` 4-view samples with their 12 exact maps (see the module docstring)."""
    meta = synthetic.read_world(world)
    files = sorted(glob.glob(os.path.join(world, "correspondences", "*.npz")))
    if files:
        out = []
        for path in files[:count]:
            with np.load(path) as npz:
                out.append(_sample_arrays(npz, os.path.basename(path)[:-4], "npz"))
        return out
    # No correspondence files: re-render the first sample of each scene from world.json.
    size = tuple(meta["size"])
    opts = synthetic.world_options(meta["difficulty"], **{
        k: tuple(v) if isinstance(v, list) else v for k, v in meta["options"].items()})
    t = synthetic.SAMPLE_FRAMES[0]
    mv = os.path.join(world, "data_scene_flow_multiview", "training")
    out = []
    for index in range(min(count, int(meta["scenes"]))):
        scene = synthetic.make_scene(synthetic.scene_rng(meta["seed"], index), size, opts)
        npz = synthetic.sample_correspondences(scene, t)
        name = f"{index:06d}_{t:02d}"
        for v, (cam, dt) in zip(VIEWS, synthetic.SAMPLE_VIEWS):
            png = os.path.join(mv, f"image_{cam + 2}", f"{index:06d}_{t + dt:02d}.png")
            stored = read_image(png).astype(np.int16)
            if stored.shape != npz[f"image_{v}"].shape or \
                    np.abs(stored - npz[f"image_{v}"].astype(np.int16)).max() > 1:
                raise DataError(f"re-rendered view {v} of sample {name} does not match {png}; "
                                "render the world with --correspondences first")
        out.append(_sample_arrays(npz, name, "rendered"))
    return out


def teacher_flows(model, images) -> Dict[tuple, np.ndarray]:
    outputs = forward_all_pairs(model, {v: tf.constant(images[v]) for v in VIEWS})
    return {p: tf.cast(outputs[p]["full_res"], tf.float32).numpy() for p in PAIRS}


def one_surface(exact, threshold: float = 0.5) -> Dict[tuple, np.ndarray]:
    """Where bilinear sampling of the exact maps is exact: [1,H,W,1] 0/1 per first leg.

    The constraints sample w_b->d at p + w_a->b and w_c->d at p + w_a->c (d = the view opposite
    a).  Across a depth edge the 2x2 bilinear footprint mixes two surfaces and the sampled map is
    wrong by up to the jump, although every map is exact at the pixel centres.  A first leg (a, x)
    keeps p where its footprint lies inside the image and the sampled map (x, d) spans less than
    ``threshold`` px over it (in u and in v); cross legs keep every pixel.
    """
    out = {p: np.ones_like(exact[p][..., :1]) for p in PAIRS}
    h, w = exact[PAIRS[0]].shape[1:3]
    yy, xx = np.mgrid[0:h, 0:w]
    for a, b, c, d in SQUARE_CORNERS:
        for x in (b, c):
            f, g = exact[(a, x)][0], exact[(x, d)][0]
            x0, y0 = np.floor(xx + f[..., 0]).astype(int), np.floor(yy + f[..., 1]).astype(int)
            inside = (x0 >= 0) & (y0 >= 0) & (x0 + 1 < w) & (y0 + 1 < h)
            x0, y0 = np.clip(x0, 0, w - 2), np.clip(y0, 0, h - 2)
            corners = np.stack([g[y0, x0], g[y0, x0 + 1], g[y0 + 1, x0], g[y0 + 1, x0 + 1]])
            spread = (corners.max(0) - corners.min(0)).max(-1)
            out[(a, x)] = (inside & (spread < threshold))[None, ..., None].astype(np.float32)
    return out


# --------------------------------------------------------------------------------------
# 1 + 4: losses and their gradients w.r.t. the 12 flows
# --------------------------------------------------------------------------------------

def _losses(images, flows, masks, cfg: Config, photometric_masks: bool):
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
        values = _losses(images, variables, masks, cfg, photometric_masks)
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


# --------------------------------------------------------------------------------------
# 2: confident pixels; 3: residuals of L_q and L_t
# --------------------------------------------------------------------------------------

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


def _shares(counts: List[Dict]) -> Dict[str, Dict[str, Optional[float]]]:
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


# --------------------------------------------------------------------------------------
# The run
# --------------------------------------------------------------------------------------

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
        values = _losses(images_t, {f"{i}_{j}": tf.constant(exact[(i, j)]) for (i, j) in PAIRS},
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
        print(f"[diagnose] sample {s['name']} done", file=sys.stderr, flush=True)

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
        "confident_share": _shares(counts),
        "residuals": {"masks": "teacher (exact_flows_exact_masks: exact fb x visibility)",
                      **{k: {f: residual_stats(v, cfg) for f, v in fam.items()}
                         for k, fam in res_pool.items()},
                      "recomputed_vs_geometric_terms_max_abs_diff": worst},
        "per_sample": per_sample,
    }


def _f(x, fmt="{:8.3f}"):
    return " " * (len(fmt.format(0.0))) if x is None else fmt.format(x)


def format_report(r) -> str:
    lp_masks = "on" if r["settings"]["photometric_masks"] else "off"
    lines = [f"checkpoint {r['checkpoint']} (step {r['checkpoint_step']}), {len(r['samples'])} samples "
             f"({r['sample_source']}) at {r['image_size']}, L_p masks {lp_masks}",
             "gradient norms w.r.t. the 12 flows (weights 1, 0.1, 0.2); "
             "cos = cos(-grad, w_exact - w) on valid px",
             f"{'point':8s} {'masks':8s} {'|gLp|':>9s} {'q/p sum':>8s} {'q/p mean':>8s} {'t/p sum':>8s} "
             f"{'t/p mean':>8s} {'cos Lp':>8s} {'cos Lq':>8s} {'cos Lt':>8s}"]
    sources = r["settings"]["mask_sources"]
    for point in POINTS:
        for source in sources:
            g = r["gradients"][point][source]
            t, ra = g["terms"], g["ratio_to_photometric"]
            lines.append(f"{point:8s} {source:8s} {t['photometric']['norm']['overall']:9.3g} "
                         + " ".join(_f(ra[k]["overall"]) for k in TERMS[1:]) + " "
                         + " ".join(_f(t[k]["cos_to_exact"]["overall"])
                                    for k in ("photometric", "quadrilateral_sum", "triangle_sum")))
    main = "own" if "own" in sources else sources[0]
    lines.append(f"per kind at the teacher, {main} masks (ratio q/p sum, t/p sum; cos Lp, Lq, Lt):")
    g = r["gradients"]["teacher"][main]
    for kind in KINDS:
        lines.append(f"  {kind:7s} " + " ".join(_f(g["ratio_to_photometric"][k][kind])
                                              for k in ("quadrilateral_sum", "triangle_sum")) + " "
                     + " ".join(_f(g["terms"][k]["cos_to_exact"][kind])
                                for k in ("photometric", "quadrilateral_sum", "triangle_sum")))
    lines.append("confident share (teacher fb masks) vs exact visibility, per kind:")
    for kind, s in r["confident_share"].items():
        lines.append(f"  {kind:7s} teacher {s['teacher_confident']:.3f}  visible {s['exact_visible']:.3f}  "
                     f"exact-maps fb {s['exact_maps_confident']:.3f}  P(visible|conf) "
                     f"{_f(s['visible_given_teacher_confident'], '{:.3f}')}")
    lines.append("|residual| under the teacher's masks: p50 / p90 / p99 px, mean psi")
    for key in ("teacher_flows", "exact_flows", "exact_flows_exact_masks"):
        for fam in ("quadrilateral", "triangle"):
            s = r["residuals"][key][fam]
            if s.get("components"):
                lines.append(f"  {key:24s} {fam:13s} {s['p50']:7.3f} {s['p90']:7.3f} {s['p99']:7.3f}"
                             f"  psi {s['mean_psi']:.3f}")
    lines.append(f"losses ({main} masks; floors L_q {r['floors']['quadrilateral_sum']:.4f}, "
                 f"L_t {r['floors']['triangle_sum']:.4f} with sum):")
    for point in POINTS:
        v = r["losses"][point][main]
        lines.append(f"  {point:8s} L_p {v['photometric']:.4f}  L_q {v['quadrilateral_sum']:.4f} / "
                     f"{v['quadrilateral_mean']:.4f}  L_t {v['triangle_sum']:.4f} / {v['triangle_mean']:.4f}"
                     f"  total {v['total_sum']:.4f} / {v['total_mean']:.4f}  (sum / mean)")
    v = r["exact_maps_fb_visible_losses"]
    lines.append(f"  exact maps under fb x visibility only (depth-edge sampling kept): L_q "
                 f"{v['quadrilateral_sum']:.4f}  L_t {v['triangle_sum']:.4f}; one-surface share of the "
                 f"first legs {r['one_surface_share_of_first_legs']:.3f}")
    return "\n".join(lines)


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", required=True, help="run folder, model folder or checkpoint prefix")
    p.add_argument("--world", required=True, help="synthetic world folder (world.json)")
    p.add_argument("--samples", type=int, default=4)
    p.add_argument("--json", default=None, help="write the full report here")
    p.add_argument("--mask-sources", default=",".join(MASK_SOURCES),
                   help="comma-separated subset of teacher,own,exact (default all)")
    p.add_argument("--photometric-masks", choices=("phase", "on", "off"), default="phase",
                   help="masks in L_p: as training at the checkpoint's step (default), always, never")
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.samples < 1:
        print("error: --samples must be >= 1", file=sys.stderr)
        return 2
    try:
        report = diagnose(args.checkpoint, args.world, args.samples, args.photometric_masks,
                          [m.strip() for m in args.mask_sources.split(",") if m.strip()])
    except (Flow2StereoError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(format_report(report))
    if args.json:
        os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump(report, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
