"""Ray casting, procedural textures and exact correspondences for the synthetic world.

All geometry is float64 and exact: a pixel's ray is intersected with every face (nearest
hit wins); a correspondence moves the hit point with its object to the other time,
projects it into the other camera, and is *visible* iff the ray cast back through that
sub-pixel location hits the same face at the same depth.  Nothing is interpolated.
"""
from __future__ import annotations

from typing import NamedTuple, Optional, Tuple

import numpy as np

from flow2stereo_tf.data.synthetic.scene import Scene, camera_pose, object_pose

View_ = Tuple[int, int]  # (camera 0 = left / 1 = right, frame index)


class View(NamedTuple):
    image: np.ndarray        # [H, W, 3] uint8 RGB
    depth: np.ndarray        # [H, W] float64, z in the camera frame (inf: no hit)
    object_id: np.ndarray    # [H, W] int64, 0 = background, k = object k (-1: no hit)
    points: np.ndarray       # [H, W, 3] float64 world points at the view's time
    face_id: np.ndarray      # [H, W] int64 face index (-1: no hit)
    textureless: np.ndarray  # [H, W] bool, pixel on a nearly uniform surface (or the sky)


class Correspondence(NamedTuple):
    flow: np.ndarray     # [..., 2] float64 (u, v) from the source pixel to its image in dst
    valid: np.ndarray    # [...] bool: visible in dst and inside it ("noc")
    defined: np.ndarray  # [...] bool: in front of dst's camera, so the flow exists ("occ")
    depth: np.ndarray    # [...] float64 depth of the point in dst's camera


# --------------------------------------------------------------------------- geometry
def pixel_grid(height: int, width: int) -> np.ndarray:
    """[H*W, 2] float64 (x, y) pixel centres in row-major order."""
    y, x = np.mgrid[0:height, 0:width].astype(np.float64)
    return np.stack([x.ravel(), y.ravel()], axis=1)


def camera_rays(scene: Scene, view: View_, xy: np.ndarray):
    """Ray origin [3] and world directions [N, 3] (camera-frame z component 1) for pixels xy [N, 2]."""
    cam = scene.camera
    rot, center = camera_pose(scene, *view)
    d_cam = np.stack([(xy[:, 0] - cam.cx) / cam.focal, (xy[:, 1] - cam.cy) / cam.focal,
                      np.ones(len(xy))], axis=1)
    return center, d_cam @ rot.T


def project(scene: Scene, view: View_, points: np.ndarray):
    """World points [N, 3] -> pixel coordinates [N, 2] and camera depth [N] in ``view``."""
    cam = scene.camera
    rot, center = camera_pose(scene, *view)
    p = (points - center) @ rot  # rot.T @ (P - C) for each row
    z = p[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        xy = np.stack([cam.focal * p[:, 0] / z + cam.cx, cam.focal * p[:, 1] / z + cam.cy], axis=1)
    return xy, z


def move_points(scene: Scene, points: np.ndarray, obj: np.ndarray, t_from: float,
                t_to: float) -> np.ndarray:
    """World points [N, 3] of objects ``obj`` [N] at time t_from -> where they are at t_to."""
    out = points.copy()
    for k in np.unique(obj[obj > 0]):
        m = obj == k
        r0, p0 = object_pose(scene, k, t_from)
        r1, p1 = object_pose(scene, k, t_to)
        local = (points[m] - p0) @ r0
        out[m] = local @ r1.T + p1
    return out


def _candidates(scene: Scene, k: int, view: View_, xy: np.ndarray) -> Optional[np.ndarray]:
    """Indices of the pixels inside object k's projected bounding box (None = all pixels)."""
    if k == 0:
        return None
    rot, trans = object_pose(scene, k, view[1])
    corners = scene.obj_corners[k] @ rot.T + trans
    cxy, z = project(scene, view, corners)
    if np.any(z <= 0.05):  # straddles the camera plane: test every pixel
        return None
    lo, hi = cxy.min(axis=0) - 1.0, cxy.max(axis=0) + 1.0
    inside = (xy[:, 0] >= lo[0]) & (xy[:, 0] <= hi[0]) & (xy[:, 1] >= lo[1]) & (xy[:, 1] <= hi[1])
    return np.nonzero(inside)[0]


def trace(scene: Scene, view: View_, xy: np.ndarray):
    """Nearest hit along each pixel's ray: depth [N] (inf: none) and face index [N] (-1: none)."""
    faces = scene.faces
    normals = faces.normal
    origin, dirs = camera_rays(scene, view, xy)
    best = np.full(len(xy), np.inf)
    best_face = np.full(len(xy), -1, dtype=np.int64)
    for k in range(scene.num_objects + 1):
        idx = _candidates(scene, k, view, xy)
        if idx is not None and len(idx) == 0:
            continue
        rot, trans = object_pose(scene, k, view[1])
        o_local = (origin - trans) @ rot
        d_local = (dirs if idx is None else dirs[idx]) @ rot
        for f in np.nonzero(faces.obj == k)[0]:
            rel = o_local - faces.origin[f]
            side = float(rel @ normals[f])
            if side <= 0 and not faces.two_sided[f]:
                continue  # back face: the camera sees only its far side
            denom = d_local @ normals[f]
            with np.errstate(divide="ignore", invalid="ignore"):
                s = -side / denom
            ok = s > 1e-9
            if np.isfinite(faces.half[f]).any():  # some axis is bounded (facades: one)
                p = rel + s[:, None] * d_local
                for axis, half in ((faces.axis1[f], faces.half[f, 0]), (faces.axis2[f], faces.half[f, 1])):
                    if np.isfinite(half):
                        ok &= np.abs(p @ axis) <= half
            target = best if idx is None else best[idx]
            ok &= s < target
            sel = np.nonzero(ok)[0] if idx is None else idx[ok]
            best[sel] = s[ok]
            best_face[sel] = f
    return best, best_face


def _footprint(scene: Scene, view: View_, rot, d_local, depth, f: int) -> np.ndarray:
    """Pixel footprint [M] in face f's (stretched) texture units, from the exact Jacobian.

    A hit p = o + s d on the plane n.(p - q) = 0 moves by s (I - d n^T / (d.n)) dd when the
    ray direction changes by dd; one pixel step in x or y changes d by R^T e_x / f or R^T e_y / f.
    The footprint is the largest step along either texture axis (axis 2 divided by the
    face's stretch, so the ground's texture, elongated in depth, looks isotropic on screen).
    """
    faces = scene.faces
    cam_rot, _ = camera_pose(scene, *view)
    n = faces.normal[f]
    dn = d_local @ n
    steps = (cam_rot[:, :2].T @ rot) / scene.camera.focal  # [2, 3] local-frame ray steps
    out = np.zeros(len(depth))
    for step in steps:
        dp = depth[:, None] * (step[None, :] - d_local * ((n @ step) / dn)[:, None])
        out = np.maximum(out, np.abs(dp @ faces.axis1[f]))
        out = np.maximum(out, np.abs(dp @ faces.axis2[f]) / faces.stretch[f])
    return out


def _face_groups(face: np.ndarray):
    """Yield (face index, pixel indices) for every face hit in ``face`` [N] (one sort, no masks)."""
    order = np.argsort(face, kind="stable")
    sorted_faces = face[order]
    starts = np.flatnonzero(np.r_[True, sorted_faces[1:] != sorted_faces[:-1]])
    ends = np.r_[starts[1:], len(face)]
    for s0, s1 in zip(starts, ends):
        if sorted_faces[s0] >= 0:
            yield int(sorted_faces[s0]), order[s0:s1]


def _surface_coords(scene: Scene, view: View_, xy, depth, face):
    """World points [N, 3], object ids [N], face coordinates [N, 2], pixel footprint [N] (metres)."""
    faces = scene.faces
    origin, dirs = camera_rays(scene, view, xy)
    points = np.full((len(xy), 3), np.nan)
    uv = np.zeros((len(xy), 2))
    footprint = np.ones(len(xy))
    obj = np.full(len(xy), -1, dtype=np.int64)
    for f, idx in _face_groups(face):
        k = faces.obj[f]
        rot, trans = object_pose(scene, k, view[1])
        d_local = dirs[idx] @ rot
        rel = (origin - trans) @ rot - faces.origin[f] + depth[idx, None] * d_local
        points[idx] = origin + depth[idx, None] * dirs[idx]
        obj[idx] = k
        uv[idx, 0] = rel @ faces.axis1[f]
        uv[idx, 1] = rel @ faces.axis2[f]
        footprint[idx] = _footprint(scene, view, rot, d_local, depth[idx], f)
    return points, obj, uv, footprint


# --------------------------------------------------------------------------- textures
_M1, _M2, _M3 = np.uint64(0x9E3779B97F4A7C15), np.uint64(0xC2B2AE3D27D4EB4F), \
    np.uint64(0x165667B19E3779F9)


# Random values for the lattice hash: one multiply-shift picks an entry (cheap, and the
# table is fixed, so textures are identical on every machine).
_TABLE = np.random.default_rng(20200614).random(1 << 16)
_M4 = np.uint64(0xD6E8FEB86659FD93)


def _mix01(h: np.ndarray) -> np.ndarray:
    """uint64 [N] (xor of scaled lattice coordinates and seed) -> float64 in [0, 1)."""
    return _TABLE[(h * _M4) >> np.uint64(48)]


def lattice_noise(u: np.ndarray, v: np.ndarray, seed: np.ndarray, edge=None) -> np.ndarray:
    """Value noise in [0, 1) at lattice coordinates (u, v) [N] (hash of the lattice corners).

    edge None: smooth (smoothstep) interpolation.  edge [N] (lattice units): piecewise
    constant cells centred on the lattice points whose borders ramp over ``edge`` - sharp
    edges, anti-aliased to the pixel footprint.
    """
    iu, iv = np.floor(u), np.floor(v)
    fu, fv = u - iu, v - iv
    if edge is None:
        wu, wv = fu * fu * (3 - 2 * fu), fv * fv * (3 - 2 * fv)
    else:
        wu = np.clip((fu - 0.5) / edge + 0.5, 0.0, 1.0)
        wv = np.clip((fv - 0.5) / edge + 0.5, 0.0, 1.0)
    # Wrapping uint64 arithmetic: (i + 1) * M == i * M + M.
    a0 = iu.astype(np.int64).view(np.uint64) * _M1
    b0 = iv.astype(np.int64).view(np.uint64) * _M2
    s = np.asarray(seed, dtype=np.int64).view(np.uint64) * _M3
    a1, b1 = a0 + _M1, b0 + _M2
    h00, h10 = _mix01(a0 ^ b0 ^ s), _mix01(a1 ^ b0 ^ s)
    h01, h11 = _mix01(a0 ^ b1 ^ s), _mix01(a1 ^ b1 ^ s)
    return (h00 + (h10 - h00) * wu) * (1 - wv) + (h01 + (h11 - h01) * wu) * wv


def _fade(wavelength, footprint):
    """Octave weight: 1 when the wavelength spans >= 4 pixels, 0 at <= 2 (no aliasing)."""
    return np.clip(wavelength / footprint / 2.0 - 1.0, 0.0, 1.0)


def fbm(u, v, seed, wavelength, footprint, octaves: int = 6) -> np.ndarray:
    """Multi-scale noise in about [-1, 1] [N]; octaves finer than 2 pixels are faded out."""
    total = np.zeros_like(u)
    norm = sum(0.65 ** o for o in range(octaves))
    sel = np.arange(len(u))
    for o in range(octaves):
        lam = wavelength[sel] / 2.0 ** o
        weight = _fade(lam, footprint[sel])
        keep = weight > 0
        sel, lam, weight = sel[keep], lam[keep], weight[keep]
        if len(sel) == 0:
            break  # octaves only get finer
        n = lattice_noise(u[sel] / lam, v[sel] / lam, seed[sel] + 7919 * o)
        total[sel] += (0.65 ** o / norm * 2.0) * weight * (n - 0.5)
    return total


def albedo(scene: Scene, face: np.ndarray, uv: np.ndarray, footprint: np.ndarray):
    """Surface colour [N, 3] in [0, 1] and a textureless flag [N] for hits on ``face`` [N]."""
    F = scene.faces
    f = np.maximum(face, 0)
    u = uv[:, 0] + F.offset[f, 0]
    v = (uv[:, 1] + F.offset[f, 1]) / F.stretch[f]
    seed = F.seed[f]
    block = F.block[f]
    cells = lattice_noise(u / block, v / block, seed + 17,
                          edge=np.clip(footprint / block, 1e-3, 1.0))
    lam2 = 2.0 * F.wavelength[f]
    smooth = lattice_noise(u / lam2, v / lam2, seed + 29) - 0.5
    mix = F.block_mix[f] * (0.5 + (cells - 0.5) * _fade(block, footprint)) \
        + F.contrast[f] * smooth * _fade(lam2, footprint)
    mix = np.clip(mix, 0.0, 1.0)[:, None]
    color = F.color_a[f] * (1 - mix) + F.color_b[f] * mix
    lum = 1.0 + F.contrast[f] * fbm(u, v, seed, F.wavelength[f], footprint)
    ramp = F.ramp_amp[f] * np.sin(2 * np.pi * np.einsum("ij,ij->i", uv, F.ramp[f]))
    out = (color * lum[:, None] + ramp[:, None]) * F.shade[f, None]
    flat = F.textureless[f].copy()
    sky = F.sky[f] & (face >= 0)
    if np.any(sky):
        out[sky], in_sky = _sky(scene, out[sky], uv[sky], footprint[sky], seed[sky])
        flat[sky] |= in_sky
    return np.clip(out, 0.0, 1.0), flat & (face >= 0)


def _sky(scene: Scene, wall: np.ndarray, uv: np.ndarray, footprint: np.ndarray, seed):
    """Blend the wall colour [N, 3] with a nearly uniform sky above a blocky skyline.

    uv = (y, x) on the wall (its axes are world y down and x right).
    """
    base, amp, cell, sky_seed = scene.skyline
    s = np.full(len(uv), int(sky_seed), dtype=np.int64)
    x = uv[:, 1] / cell
    height = base + amp * lattice_noise(x, np.zeros_like(x), s,
                                        edge=np.clip(footprint / cell, 1e-3, 1.0))
    w = np.clip((-height - uv[:, 0]) / footprint + 0.5, 0.0, 1.0)[:, None]  # 1 above the skyline
    up = np.clip(-uv[:, 0] / 40.0, 0.0, 1.0)[:, None]
    sky = np.array([0.75, 0.85, 0.95]) * (1 - up) + np.array([0.45, 0.6, 0.9]) * up
    sky = sky * (1.0 + 0.01 * fbm(uv[:, 1], uv[:, 0], s, np.full(len(uv), 20.0), footprint, 1))[:, None]
    return wall * (1 - w) + sky * w, w[:, 0] > 0.5


def _camera_response(scene: Scene, view: View_, linear: np.ndarray) -> np.ndarray:
    """Gain/offset of the camera (the stereo illumination difference), noise, 8-bit."""
    cam, t = view
    img = linear * scene.gain[cam] + scene.bias[cam]
    if scene.noise > 0:
        rng = np.random.default_rng([scene.noise_seed, cam, t])
        img = img + rng.normal(0.0, scene.noise, size=img.shape)
    return np.rint(np.clip(img, 0.0, 1.0) * 255.0).astype(np.uint8)


# --------------------------------------------------------------------------- views
def render_view(scene: Scene, camera: int, time: int) -> View:
    """Render camera ``camera`` (0 left, 1 right) at frame ``time``: image, depth, ids, points."""
    h, w = scene.camera.height, scene.camera.width
    view = (int(camera), int(time))
    xy = pixel_grid(h, w)
    depth, face = trace(scene, view, xy)
    points, obj, uv, footprint = _surface_coords(scene, view, xy, depth, face)
    color, flat = albedo(scene, face, uv, footprint)
    image = _camera_response(scene, view, color.reshape(h, w, 3))
    return View(image=image, depth=depth.reshape(h, w), object_id=obj.reshape(h, w),
                points=points.reshape(h, w, 3), face_id=face.reshape(h, w),
                textureless=flat.reshape(h, w))


def match_points(scene: Scene, points: np.ndarray, obj: np.ndarray, face: np.ndarray,
                 src: View_, dst: View_, src_xy: np.ndarray) -> Correspondence:
    """Exact correspondence of hits (points/obj/face [N], seen at src_xy [N, 2]) in view ``dst``."""
    cam = scene.camera
    hit = face >= 0
    moved = move_points(scene, np.where(hit[:, None], points, 0.0), obj, src[1], dst[1])
    xy, z = project(scene, dst, moved)
    defined = hit & (z > 1e-3)
    inside = defined & (xy[:, 0] >= 0) & (xy[:, 0] <= cam.width - 1) \
        & (xy[:, 1] >= 0) & (xy[:, 1] <= cam.height - 1)
    idx = np.nonzero(inside)[0]
    valid = np.zeros(len(points), dtype=bool)
    if len(idx):
        d_back, f_back = trace(scene, dst, xy[idx])
        valid[idx] = (f_back == face[idx]) & (np.abs(d_back - z[idx]) <= 1e-6 * z[idx] + 1e-9)
    flow = np.where(defined[:, None], xy - src_xy, 0.0)
    return Correspondence(flow=flow, valid=valid, defined=defined, depth=np.where(defined, z, np.inf))


def correspondence_at(scene: Scene, src: View_, dst: View_, xy: np.ndarray) -> Correspondence:
    """Exact correspondence from sub-pixel locations xy [N, 2] of ``src`` into ``dst`` (ray cast at xy)."""
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    depth, face = trace(scene, src, xy)
    points, obj, _, _ = _surface_coords(scene, src, xy, depth, face)
    return match_points(scene, points, obj, face, src, dst, xy)


def correspondence_full(scene: Scene, src: View_, dst: View_,
                        view: Optional[View] = None) -> Correspondence:
    """Dense exact correspondence of every pixel of ``src`` into ``dst``; fields are [H, W(, 2)].

    ``view`` (the rendered ``src``) avoids casting its rays again.
    """
    h, w = scene.camera.height, scene.camera.width
    if view is None:
        xy = pixel_grid(h, w)
        depth, face = trace(scene, src, xy)
        points, obj, _, _ = _surface_coords(scene, src, xy, depth, face)
    else:
        xy = pixel_grid(h, w)
        points, obj, face = view.points.reshape(-1, 3), view.object_id.ravel(), view.face_id.ravel()
    c = match_points(scene, points, obj, face, src, dst, xy)
    return Correspondence(flow=c.flow.reshape(h, w, 2), valid=c.valid.reshape(h, w),
                          defined=c.defined.reshape(h, w), depth=c.depth.reshape(h, w))


def correspondence(scene: Scene, src: View_, dst: View_, view: Optional[View] = None):
    """(flow [H, W, 2] float64, valid [H, W] bool): exact map from view src to view dst.

    src/dst are (camera, frame); valid = the pixel's surface point is visible in dst and
    lands inside it.  Flow is geometric everywhere the point is in front of dst's camera
    (also where it is occluded), 0 elsewhere.
    """
    c = correspondence_full(scene, src, dst, view)
    return c.flow, c.valid
