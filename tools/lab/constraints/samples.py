"""The first 4-view samples of a synthetic world with their 12 exact maps, and where
bilinear sampling of those maps stays exact."""
from __future__ import annotations

import glob
import os
from typing import Dict, List

import numpy as np
import tensorflow as tf

from flow2stereo_tf.data import synthetic
from flow2stereo_tf.data.io import read_image
from flow2stereo_tf.errors import DataError
from flow2stereo_tf.networks.all_pairs import forward_all_pairs
from flow2stereo_tf.views import PAIRS, SQUARE_CORNERS, VIEWS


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
