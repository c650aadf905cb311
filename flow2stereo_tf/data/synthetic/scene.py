"""The synthetic world's content: difficulty knobs, camera rig, trajectory, surfaces.

Everything here is pure data built from a numpy ``Generator``; rendering lives in
:mod:`flow2stereo_tf.data.synthetic.render`.

Coordinates (metres): the world frame is the left camera at frame 0 (x right, y down,
z forward); the ground is the plane y = +camera_height, the far wall the plane
z = wall_depth.  Camera c (0 = left, 1 = right) at frame t sits at
``ego_center[t] + ego_rot[t] @ (c * baseline, 0, 0)`` and looks along
``ego_rot[t] @ (0, 0, 1)``.  A pixel (x, y) (x = column, y = row, pixel centres at
integers, principal point at the image centre) sees the ray direction
``ego_rot[t] @ ((x - cx) / f, (y - cy) / f, 1)``, so the ray parameter *is* the depth.

Every surface is a planar rectangle (a "face", possibly unbounded) fixed in the local
frame of its object; object 0 is the static background, object k > 0 moves rigidly
with pose ``R_y(yaw0 + yaw_rate * t), p0 + velocity * t``.  Textures are functions of
the face's own 2D coordinates, so a surface point has the same colour in every view.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Dict, Tuple

import numpy as np

from flow2stereo_tf.errors import ConfigError

# How a rendered world is laid out on disk: KITTI's multi-view tree, or left/ right/ folders.
LAYOUTS = ("kitti", "folders")

NUM_FRAMES = 21
REFERENCE_FRAME = 10  # the KITTI benchmark frame; objects are placed to be seen there


@dataclass(frozen=True)
class WorldOptions:
    """Knobs of the world (per-scene values are drawn uniformly from the ranges)."""
    objects: Tuple[int, int] = (4, 7)          # number of moving objects (inclusive range)
    box_fraction: float = 0.7                  # the others are two-sided planar patches
    camera_speed: Tuple[float, float] = (0.5, 1.0)  # forward metres per frame
    yaw_rate: float = 0.01                     # max |camera yaw| radians per frame
    object_speed: float = 1.2                  # max object speed, metres per frame
    object_yaw_rate: float = 0.03              # max |object yaw| radians per frame
    object_depth: Tuple[float, float] = (4.0, 25.0)  # object depth at frame 10
    min_distance: float = 2.5                  # objects keep this clearance from the cameras
    textureless_objects: float = 0.25          # probability that an object is nearly uniform
    sky: bool = True                           # nearly uniform sky band above a skyline
    facades: float = 0.8                       # probability of a building facade on each side
    wall_depth: Tuple[float, float] = (70.0, 100.0)
    stereo_gain: float = 0.15                  # right camera gain in [1 - g, 1 + g]
    stereo_bias: float = 0.03                  # right camera offset in [-b, b] (0..1 scale)
    noise: float = 1.0 / 255                   # sensor noise std (0..1 scale), every view
    focal: float = 0.58                        # focal length / image width (KITTI: 721/1242)
    baseline: float = 0.54                     # metres (KITTI)
    camera_height: float = 1.65                # metres above the ground (KITTI)


PRESETS: Dict[str, Dict[str, object]] = {
    # Tests: few slow objects, all textured, identical cameras, no noise.
    "easy": dict(objects=(2, 3), camera_speed=(0.3, 0.5), yaw_rate=0.004, object_speed=0.3,
                 object_yaw_rate=0.01, object_depth=(6.0, 25.0), textureless_objects=0.0,
                 sky=False, stereo_gain=0.0, stereo_bias=0.0, noise=0.0),
    # The default and the ablation world: occluding movers, tens-of-pixel
    # displacements, textureless sky/objects, a camera gain difference.
    "medium": {},
    "hard": dict(objects=(6, 10), camera_speed=(0.8, 1.4), yaw_rate=0.02, object_speed=2.0,
                 object_yaw_rate=0.05, object_depth=(3.5, 25.0), textureless_objects=0.4,
                 stereo_gain=0.25, stereo_bias=0.05, noise=2.0 / 255),
}


def world_options(difficulty: str = "medium", **overrides) -> WorldOptions:
    """The preset ``difficulty`` with explicit knobs replaced; ConfigError on bad input."""
    if difficulty not in PRESETS:
        raise ConfigError(f"difficulty must be one of {sorted(PRESETS)}, got {difficulty!r}")
    names = {f.name: f for f in dataclasses.fields(WorldOptions)}
    values = dict(PRESETS[difficulty])
    for key, value in overrides.items():
        if key not in names:
            raise ConfigError(f"unknown synthetic-world option {key!r}; known: {sorted(names)}")
        values[key] = value
    opts = WorldOptions(**values)
    _check_options(opts)
    return opts


def _check_options(o: WorldOptions) -> None:
    def rng_ok(name, lo_min=0.0):
        lo, hi = getattr(o, name)
        if not (lo_min <= lo <= hi):
            raise ConfigError(f"option {name} must be a range lo <= hi with lo >= {lo_min}, "
                              f"got {getattr(o, name)}")
    rng_ok("objects")
    rng_ok("camera_speed")
    rng_ok("object_depth", 0.5)
    rng_ok("wall_depth", 1.0)
    if o.objects[1] > 200:
        raise ConfigError(f"option objects: at most 200 objects (obj_map is uint8), got {o.objects}")
    for name in ("box_fraction", "textureless_objects", "facades"):
        if not 0.0 <= getattr(o, name) <= 1.0:
            raise ConfigError(f"option {name} must be in [0, 1], got {getattr(o, name)}")
    for name in ("yaw_rate", "object_speed", "object_yaw_rate", "min_distance", "stereo_gain",
                 "stereo_bias", "noise"):
        if getattr(o, name) < 0:
            raise ConfigError(f"option {name} must be >= 0, got {getattr(o, name)}")
    if o.stereo_gain >= 1.0:
        raise ConfigError(f"option stereo_gain must be < 1, got {o.stereo_gain}")
    for name in ("focal", "baseline", "camera_height"):
        if getattr(o, name) <= 0:
            raise ConfigError(f"option {name} must be > 0, got {getattr(o, name)}")
    travel = o.camera_speed[1] * (NUM_FRAMES - 1)
    if o.wall_depth[0] <= travel + 5.0:
        raise ConfigError(f"option wall_depth must stay > 5 m ahead of the camera path "
                          f"(> {travel + 5.0:g} m for camera_speed {o.camera_speed}), got {o.wall_depth}")


@dataclass(frozen=True)
class Camera:
    """Rectified pinhole stereo rig (pixels and metres)."""
    height: int
    width: int
    focal: float
    baseline: float

    @property
    def cx(self) -> float:
        return (self.width - 1) / 2.0

    @property
    def cy(self) -> float:
        return (self.height - 1) / 2.0


@dataclass
class Faces:
    """F planar rectangles in their objects' local frames (arrays of length F)."""
    obj: np.ndarray         # [F] int, owning object (0 = background)
    origin: np.ndarray      # [F, 3] centre of the rectangle
    axis1: np.ndarray       # [F, 3] unit texture axis 1
    axis2: np.ndarray       # [F, 3] unit texture axis 2; normal = axis1 x axis2 (front side)
    half: np.ndarray        # [F, 2] half extents along the axes (inf = unbounded plane)
    two_sided: np.ndarray   # [F] bool (patches); boxes and background are one-sided
    # texture parameters
    seed: np.ndarray        # [F] int64
    wavelength: np.ndarray  # [F] coarsest noise wavelength, metres
    contrast: np.ndarray    # [F] multiplicative noise amplitude
    block: np.ndarray       # [F] block (edge pattern) cell size, metres
    block_mix: np.ndarray   # [F] 0..1 how much the block colours differ
    color_a: np.ndarray     # [F, 3]
    color_b: np.ndarray     # [F, 3]
    ramp: np.ndarray        # [F, 2] smooth gradient, cycles per metre along the axes
    ramp_amp: np.ndarray    # [F]
    shade: np.ndarray       # [F] Lambertian factor baked in from the local normal
    offset: np.ndarray      # [F, 2] texture coordinate offset
    stretch: np.ndarray     # [F] texture elongation along axis 2 (the ground: along depth)
    sky: np.ndarray         # [F] bool, face has the sky band (the wall)
    textureless: np.ndarray  # [F] bool

    @property
    def normal(self) -> np.ndarray:
        return np.cross(self.axis1, self.axis2)

    def __len__(self) -> int:
        return len(self.obj)


@dataclass
class Scene:
    camera: Camera
    ego_rot: np.ndarray      # [T, 3, 3] world-from-left-camera rotation per frame
    ego_center: np.ndarray   # [T, 3] left camera centre per frame
    obj_p0: np.ndarray       # [K+1, 3] object position at t = 0 (object 0: zeros)
    obj_velocity: np.ndarray  # [K+1, 3] metres per frame
    obj_yaw0: np.ndarray     # [K+1]
    obj_yaw_rate: np.ndarray  # [K+1] radians per frame
    obj_radius: np.ndarray   # [K+1] bounding-sphere radius (object 0: inf)
    obj_corners: np.ndarray  # [K+1, 8, 3] local bounding-box corners (object 0: zeros)
    faces: Faces
    gain: np.ndarray         # [2, 3] per camera, per channel
    bias: np.ndarray         # [2]
    noise: float
    noise_seed: int
    skyline: np.ndarray      # [4] sky band parameters (base height, amplitude, cell, seed)

    @property
    def num_objects(self) -> int:
        return len(self.obj_p0) - 1


def yaw_matrix(yaw: float) -> np.ndarray:
    """[3, 3] rotation about the (downward) y axis; positive yaw turns +z towards +x."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def object_pose(scene: Scene, k: int, t: float) -> Tuple[np.ndarray, np.ndarray]:
    """World-from-local (R [3, 3], T [3]) of object k at (possibly fractional) time t."""
    rot = yaw_matrix(scene.obj_yaw0[k] + scene.obj_yaw_rate[k] * t)
    return rot, scene.obj_p0[k] + scene.obj_velocity[k] * t


def camera_pose(scene: Scene, cam: int, t: int) -> Tuple[np.ndarray, np.ndarray]:
    """World-from-camera (R [3, 3], centre [3]) of camera ``cam`` (0 left, 1 right) at frame t."""
    rot = scene.ego_rot[t]
    return rot, scene.ego_center[t] + rot[:, 0] * (cam * scene.camera.baseline)


# --------------------------------------------------------------------------- construction
def _box_faces(half: np.ndarray):
    """The 6 outward faces of a box with half sizes ``half`` [3]: (origin, axis1, axis2, ext)."""
    e = np.eye(3)
    out = []
    # (normal axis, sign, axis1, axis2) with axis1 x axis2 = sign * e[normal]
    for n, sign, a1, a2 in ((0, 1, 1, 2), (0, -1, 2, 1), (1, 1, 2, 0), (1, -1, 0, 2),
                            (2, 1, 0, 1), (2, -1, 1, 0)):
        out.append((sign * half[n] * e[n], e[a1], e[a2], np.array([half[a1], half[a2]])))
    return out


def _texture_params(rng: np.random.Generator, textureless: bool, scale: float = 1.0) -> dict:
    """Texture of one face; ``scale`` multiplies its feature sizes (the far wall: large)."""
    p = _texture_params_unit(rng, textureless)
    p["wavelength"] *= scale
    p["block"] *= scale
    p["ramp"] = p["ramp"] / scale
    return p


def _texture_params_unit(rng: np.random.Generator, textureless: bool) -> dict:
    # Moderately saturated colours: a random colour pulled towards grey.
    hue = 0.5 * rng.uniform(0.1, 0.9, size=3) + 0.5 * rng.uniform(0.2, 0.8)
    other = np.clip(hue + rng.normal(0.0, 0.35, size=3), 0.05, 0.95)
    if textureless:
        # Nearly uniform: a faint smooth gradient and noise well below census contrast.
        return dict(wavelength=rng.uniform(1.0, 3.0), contrast=0.015, block=1.0, block_mix=0.0,
                    color_a=hue, color_b=hue, ramp=rng.normal(0, 0.05, size=2), ramp_amp=0.02,
                    textureless=True)
    return dict(wavelength=rng.uniform(0.5, 2.0), contrast=rng.uniform(0.5, 0.9),
                block=rng.uniform(0.15, 0.8), block_mix=rng.uniform(0.5, 1.0),
                color_a=hue, color_b=other, ramp=rng.normal(0, 0.08, size=2),
                ramp_amp=rng.uniform(0.0, 0.15), textureless=False)


class _FaceList:
    """Accumulates faces, then packs them into :class:`Faces`."""

    def __init__(self, rng: np.random.Generator):
        self.rng = rng
        self.rows = []

    def add(self, obj, origin, axis1, axis2, half, two_sided, tex, sky=False, stretch=1.0):
        normal = np.cross(axis1, axis2)
        light = np.array([0.3, -0.8, -0.5]) / np.linalg.norm([0.3, -0.8, -0.5])
        shade = 0.55 + 0.45 * max(0.0, float(normal @ light)) if obj > 0 else 1.0
        self.rows.append(dict(obj=obj, origin=origin, axis1=axis1, axis2=axis2, half=half,
                              two_sided=two_sided, seed=int(self.rng.integers(1, 2**31)),
                              shade=shade, offset=self.rng.uniform(-50, 50, size=2), sky=sky,
                              stretch=stretch,
                              **tex))

    def pack(self) -> Faces:
        cols = {f.name: np.array([r[f.name] for r in self.rows]) for f in dataclasses.fields(Faces)}
        cols["obj"] = cols["obj"].astype(np.int64)
        cols["seed"] = cols["seed"].astype(np.int64)
        for name in ("origin", "axis1", "axis2", "half", "wavelength", "contrast", "block",
                     "block_mix", "color_a", "color_b", "ramp", "ramp_amp", "shade", "offset", "stretch"):
            cols[name] = cols[name].astype(np.float64)
        return Faces(**cols)


def _ego_trajectory(rng: np.random.Generator, o: WorldOptions):
    """Forward motion with a constant small yaw rate: ([T, 3, 3], [T, 3])."""
    speed = rng.uniform(*o.camera_speed)
    yaw_rate = rng.uniform(-o.yaw_rate, o.yaw_rate)
    rots = np.stack([yaw_matrix(yaw_rate * t) for t in range(NUM_FRAMES)])
    centers = np.zeros((NUM_FRAMES, 3))
    for t in range(1, NUM_FRAMES):
        heading = yaw_matrix(yaw_rate * (t - 0.5))[:, 2]
        centers[t] = centers[t - 1] + speed * heading
    return rots, centers


def _clear_of_cameras(p0, vel, radius, rots, centers, o: WorldOptions, cam: Camera) -> bool:
    """The object's bounding sphere keeps min_distance from both cameras at every frame."""
    t = np.arange(NUM_FRAMES)[:, None]
    pos = p0 + vel * t
    for c in (0, 1):
        cc = centers + rots[:, :, 0] * (c * cam.baseline)
        if np.min(np.linalg.norm(pos - cc, axis=1)) < radius + o.min_distance:
            return False
    return True


def _clear_of_objects(p0, vel, radius, placed) -> bool:
    """No two objects' bounding spheres overlap at any frame (so movers never interpenetrate)."""
    t = np.arange(NUM_FRAMES)[:, None]
    for q0, qv, qr in placed:
        if np.min(np.linalg.norm((p0 + vel * t) - (q0 + qv * t), axis=1)) < radius + qr:
            return False
    return True


def make_scene(rng: np.random.Generator, size: Tuple[int, int] = (128, 384),
               options: WorldOptions = None) -> Scene:
    """Draw one scene (rig, 21-frame trajectory, background and moving objects) from ``rng``."""
    o = options if options is not None else world_options()
    height, width = size
    cam = Camera(height=int(height), width=int(width), focal=o.focal * width, baseline=o.baseline)
    rots, centers = _ego_trajectory(rng, o)
    faces = _FaceList(rng)

    # Background (object 0): the ground plane (normal up = -y) and the far wall (normal -z).
    h = o.camera_height
    faces.add(0, np.array([0.0, h, 0.0]), np.array([1.0, 0, 0]), np.array([0, 0, 1.0]),
              np.array([np.inf, np.inf]), False, _texture_params(rng, False), stretch=2.0)
    wall = rng.uniform(*o.wall_depth)
    faces.add(0, np.array([0.0, 0.0, wall]), np.array([0, 1.0, 0]), np.array([1.0, 0, 0]),
              np.array([np.inf, np.inf]), False, _texture_params(rng, False, scale=6.0), sky=o.sky)

    # Facades along the street (planes x = const, bounded in height, endless in depth),
    # kept clear of the camera path; objects stay between them.
    limits = [-np.inf, np.inf]
    for side in (-1, 1):
        if rng.uniform() >= o.facades:
            continue
        x = side * (np.max(side * centers[:, 0]) + rng.uniform(5.0, 14.0))
        tall = rng.uniform(4.0, 14.0)
        axes = (np.array([0, 1.0, 0]), np.array([0, 0, 1.0]))[::-side]  # normal faces the street
        half = np.array([tall / 2, np.inf])[::-side]
        faces.add(0, np.array([x, h - tall / 2, 0.0]), axes[0], axes[1], half, False,
                  _texture_params(rng, False, scale=2.0))
        limits[(side + 1) // 2] = x

    ref_rot, ref_c = rots[REFERENCE_FRAME], centers[REFERENCE_FRAME]
    n_obj = int(rng.integers(o.objects[0], o.objects[1] + 1))
    p0s, vels, yaws, yaw_rates, radii, corners = [np.zeros(3)], [np.zeros(3)], [0.0], [0.0], \
        [np.inf], [np.zeros((8, 3))]
    placed = []
    k = 0
    for _attempt in range(50 * max(n_obj, 1)):
        if k == n_obj:
            break
        is_box = rng.uniform() < o.box_fraction
        if is_box:  # car- or crate-like, resting on the ground
            half = np.array([rng.uniform(0.6, 1.2), rng.uniform(0.5, 1.1), rng.uniform(0.6, 2.4)])
            y_local = h - half[1]
        else:  # a sign or panel standing up, possibly above the ground
            half = np.array([rng.uniform(0.6, 2.0), rng.uniform(0.5, 1.5), 0.0])
            y_local = h - half[1] - rng.uniform(0.0, 1.5)
        radius = float(np.linalg.norm(half))
        # Biased towards the near end (big objects, large disparities and occlusions).
        lo, hi = o.object_depth
        depth = lo + (hi - lo) * rng.uniform() ** 1.5
        half_fov = (width / 2.0) / cam.focal
        x_cam = rng.uniform(-0.9, 0.9) * depth * half_fov
        center_ref = ref_c + ref_rot @ np.array([x_cam, 0.0, depth])
        center_ref[1] = y_local
        if not limits[0] + radius < center_ref[0] < limits[1] - radius:
            continue  # inside a facade
        speed = rng.uniform(0.0, o.object_speed)
        heading = rng.uniform(-np.pi, np.pi)
        vel = speed * np.array([np.sin(heading), 0.0, np.cos(heading)])
        p0 = center_ref - vel * REFERENCE_FRAME
        if not (_clear_of_cameras(p0, vel, radius, rots, centers, o, cam)
                and _clear_of_objects(p0, vel, radius, placed)):
            continue
        k += 1
        placed.append((p0, vel, radius))
        textureless = rng.uniform() < o.textureless_objects
        if is_box:
            for origin, a1, a2, ext in _box_faces(half):
                faces.add(k, origin, a1, a2, ext, False, _texture_params(rng, textureless))
        else:
            faces.add(k, np.zeros(3), np.array([1.0, 0, 0]), np.array([0, 1.0, 0]), half[:2], True,
                      _texture_params(rng, textureless))
        sgn = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
        p0s.append(p0)
        vels.append(vel)
        yaws.append(rng.uniform(-np.pi, np.pi) if is_box else rng.uniform(-0.6, 0.6))
        yaw_rates.append(rng.uniform(-o.object_yaw_rate, o.object_yaw_rate))
        radii.append(radius)
        corners.append(sgn * half)

    gain = np.ones((2, 3))
    gain[1] = rng.uniform(1 - o.stereo_gain, 1 + o.stereo_gain) * \
        (1 + rng.uniform(-0.2, 0.2, size=3) * o.stereo_gain)  # slight colour cast too
    bias = np.array([0.0, rng.uniform(-o.stereo_bias, o.stereo_bias)])
    skyline = np.array([rng.uniform(7.0, 12.0), rng.uniform(3.0, 12.0), rng.uniform(4.0, 15.0),
                        float(rng.integers(1, 2**31))])
    return Scene(camera=cam, ego_rot=rots, ego_center=centers, obj_p0=np.array(p0s),
                 obj_velocity=np.array(vels), obj_yaw0=np.array(yaws),
                 obj_yaw_rate=np.array(yaw_rates), obj_radius=np.array(radii),
                 obj_corners=np.array(corners), faces=faces.pack(), gain=gain, bias=bias,
                 noise=float(o.noise), noise_seed=int(rng.integers(1, 2**31)), skyline=skyline)
