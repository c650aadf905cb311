"""A tiny analytic rigid scene with closed-form correspondence maps between the 4 views.

Written for the loss / geometry tests only (independent of the library code).
Rectified pinhole stereo rig: focal f, principal point at the image centre, baseline
B along +X.  Views: 1 = left t (centre 0), 2 = right t (centre (B,0,0)), 3 = left t+1
(centre T), 4 = right t+1 (centre T + (B,0,0)); no rotation.  The world is a set of
fronto-parallel planes (Z = const), each optionally a finite rectangle and each with
its own translation from t to t+1.  A pixel sees the nearest plane its ray hits.

For a fronto-parallel plane and a translating camera every map w_i->j is affine in
the pixel position (piecewise affine with several planes), so bilinear sampling of a
map reproduces it exactly wherever the 2x2 footprint stays on one plane.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Dict, List, Optional, Tuple

import numpy as np

VIEWS = (1, 2, 3, 4)
PAIRS = tuple((i, j) for i in VIEWS for j in VIEWS if i != j)
_TIME = {1: 0, 2: 0, 3: 1, 4: 1}


@dataclass
class Plane:
    depth: float                                   # world Z at time t
    rect: Optional[Tuple[float, float, float, float]] = None  # (x0, x1, y0, y1) world, time t
    motion: Tuple[float, float, float] = (0.0, 0.0, 0.0)     # translation t -> t+1
    seed: int = 0                                  # texture seed


@dataclass
class Scene:
    height: int
    width: int
    focal: float
    baseline: float
    camera_motion: Tuple[float, float, float]
    planes: List[Plane] = field(default_factory=list)

    @property
    def cx(self):
        return (self.width - 1) / 2.0

    @property
    def cy(self):
        return (self.height - 1) / 2.0

    def center(self, view: int) -> np.ndarray:
        c = np.zeros(3)
        if view in (2, 4):
            c[0] += self.baseline
        if _TIME[view] == 1:
            c += np.asarray(self.camera_motion, float)
        return c


def _grid(scene: Scene):
    y, x = np.mgrid[0:scene.height, 0:scene.width].astype(np.float64)
    return x, y


def _trace(scene: Scene, view: int, x: np.ndarray, y: np.ndarray):
    """Nearest plane hit by the rays through (x, y) of ``view``: (plane id, X, Y object coords)."""
    c = scene.center(view)
    t = _TIME[view]
    best = np.full(x.shape, np.inf)
    pid = np.full(x.shape, -1, np.int64)
    ox = np.zeros(x.shape)
    oy = np.zeros(x.shape)
    for k, pl in enumerate(scene.planes):
        m = np.asarray(pl.motion, float) * t
        z_rel = pl.depth + m[2] - c[2]
        if z_rel <= 0:
            continue
        wx = (x - scene.cx) * z_rel / scene.focal + c[0]
        wy = (y - scene.cy) * z_rel / scene.focal + c[1]
        objx, objy = wx - m[0], wy - m[1]  # object coordinates (position at time t)
        hit = np.ones(x.shape, bool)
        if pl.rect is not None:
            x0, x1, y0, y1 = pl.rect
            hit = (objx >= x0) & (objx < x1) & (objy >= y0) & (objy < y1)
        better = hit & (z_rel < best)
        best = np.where(better, z_rel, best)
        pid = np.where(better, k, pid)
        ox = np.where(better, objx, ox)
        oy = np.where(better, objy, oy)
    return pid, ox, oy


def _project(scene: Scene, view: int, pid: np.ndarray, ox: np.ndarray, oy: np.ndarray):
    c = scene.center(view)
    t = _TIME[view]
    qx = np.zeros(ox.shape)
    qy = np.zeros(oy.shape)
    for k, pl in enumerate(scene.planes):
        m = np.asarray(pl.motion, float) * t
        z_rel = pl.depth + m[2] - c[2]
        sel = pid == k
        qx = np.where(sel, scene.focal * (ox + m[0] - c[0]) / z_rel + scene.cx, qx)
        qy = np.where(sel, scene.focal * (oy + m[1] - c[1]) / z_rel + scene.cy, qy)
    return qx, qy


def _texture(seed: int, ox: np.ndarray, oy: np.ndarray) -> np.ndarray:
    """Smooth RGB texture in object coordinates: sums of random sinusoids, in [0.05, 0.95]."""
    rng = np.random.RandomState(1000 + seed)
    out = np.zeros(ox.shape + (3,))
    for ch in range(3):
        acc = np.zeros(ox.shape)
        for _ in range(6):
            freq = rng.uniform(3.0, 12.0)
            ang = rng.uniform(0, 2 * np.pi)
            phase = rng.uniform(0, 2 * np.pi)
            acc += np.sin(freq * (np.cos(ang) * ox + np.sin(ang) * oy) + phase)
        out[..., ch] = acc
    out = (out - out.min()) / (out.max() - out.min() + 1e-12)
    return 0.05 + 0.9 * out


def render(scene: Scene) -> Dict[int, np.ndarray]:
    """{view: [H, W, 3] float32 RGB in [0, 1]} (no quantisation)."""
    x, y = _grid(scene)
    images = {}
    for v in VIEWS:
        pid, ox, oy = _trace(scene, v, x, y)
        img = np.zeros((scene.height, scene.width, 3))
        for k, pl in enumerate(scene.planes):
            sel = pid == k
            img[sel] = _texture(pl.seed, ox, oy)[sel]
        images[v] = img.astype(np.float32)
    return images


def correspondences(scene: Scene):
    """Exact maps and visibility.

    Returns:
      flows: {(i, j): [H, W, 2] float64}: p in I_i -> its point's projection in I_j;
      visible: {(i, j): [H, W] bool}: the point is seen in I_j (same plane at q) and q
        lies inside the support of the TF1 warp, [0, W-1) x [0, H-1) (a sample on the
        last row / column returns 0 there, so it is unusable).
    """
    x, y = _grid(scene)
    flows, visible = {}, {}
    traced = {v: _trace(scene, v, x, y) for v in VIEWS}
    for (i, j) in PAIRS:
        pid, ox, oy = traced[i]
        qx, qy = _project(scene, j, pid, ox, oy)
        flows[(i, j)] = np.stack([qx - x, qy - y], axis=-1)
        inside = (qx >= 0) & (qx < scene.width - 1) & (qy >= 0) & (qy < scene.height - 1)
        pid_j, _, _ = _trace(scene, j, qx, qy)
        visible[(i, j)] = inside & (pid_j == pid) & (pid >= 0)
    return flows, visible


def batch(maps: Dict, dtype=np.float32, channel: bool = False) -> Dict:
    """Add a batch axis (and a channel axis for 2-D masks)."""
    out = {}
    for k, v in maps.items():
        a = np.asarray(v, dtype)
        if channel:
            a = a[..., None]
        out[k] = a[None]
    return out


# ----------------------------------------------------------------------------- scenes

def smooth_scene() -> Scene:
    """One fronto-parallel plane, camera moving forward and sideways: affine maps, depth change.

    d_t = fB/Z = 2.5 px, d_t+1 = fB/(Z - 0.4) = 2.78 px, so u_r - u_l = d_t - d_t+1 != 0 (Eq. 9).
    """
    return Scene(height=32, width=48, focal=40.0, baseline=0.25,
                 camera_motion=(0.15, -0.05, 0.4), planes=[Plane(depth=4.0, seed=1)])


def two_plane_scene() -> Scene:
    """Background at d = 2 px plus a foreground rectangle at d = 4 px that moves on its own.

    Integer displacements everywhere (bg flow (1, 0), fg flow (4, 1)), so every sample
    lands on a pixel centre; the fg occludes bg pixels in the other views.
    """
    f, b = 50.0, 0.2
    return Scene(height=40, width=64, focal=f, baseline=b, camera_motion=(-0.1, 0.0, 0.0),
                 planes=[Plane(depth=5.0, seed=2),
                         Plane(depth=2.5, rect=(-0.6, 0.5, -0.35, 0.3), motion=(0.1, 0.05, 0.0),
                               seed=3)])


def moving_depth_scene() -> Scene:
    """Two planes with forward ego-motion and an object moving in depth: non-integer maps."""
    return Scene(height=40, width=64, focal=50.0, baseline=0.2, camera_motion=(0.05, 0.02, 0.3),
                 planes=[Plane(depth=6.0, seed=4),
                         Plane(depth=2.5, rect=(-0.5, 0.45, -0.3, 0.25), motion=(0.12, 0.0, -0.2),
                               seed=5)])


# ------------------------------------------------------------- independent numpy helpers

def psi_np(x, eps=0.01, q=0.4):
    return (np.abs(x) + eps) ** q


def robust_np(diff, mask):
    """The TF1 abs_robust_loss rule in float64."""
    diff = np.asarray(diff, np.float64)
    mask = np.asarray(mask, np.float64)
    return float((psi_np(diff) * mask).sum() / (2.0 * mask.sum() + 1e-6))
