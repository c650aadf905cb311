"""A procedural stereo-video world with exact ground truth, written in the KITTI 2015 layout.

Public API::

    stats = render_world("out/", scenes=20, size=(128, 384), seed=0, difficulty="medium")
    scene = make_scene(np.random.default_rng(0), (128, 384), world_options("easy"))
    view = render_view(scene, camera=0, time=10)          # image, depth, object_id, points, ...
    flow, valid = correspondence(scene, (0, 10), (0, 11))  # exact left 10 -> left 11 flow

Layout written under ROOT (see docs/synthetic.md)::

    data_scene_flow_multiview/training/image_{2,3}/SSSSSS_TT.png     TT = 00..20 (layout "kitti")
    sequences/SSSSSS_AA-BB/{left,right}/TT.png   (layout "folders", instead of the line above:
                                   the frames of the training samples, 00-08 and 13-20)
    data_scene_flow/training/image_{2,3}/SSSSSS_{10,11}.png
    data_scene_flow/training/{flow_occ,flow_noc,disp_occ_0,disp_noc_0,disp_occ_1,disp_noc_1,obj_map}/SSSSSS_10.png
    correspondences/SSSSSS_TT.npz   image_1..4, flow_I_J, valid_I_J (I != J in 1..4)
    world.json                       parameters and statistics
"""
from __future__ import annotations

import dataclasses
import json
import os
import shutil
import time
from concurrent.futures import ProcessPoolExecutor
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

from flow2stereo_tf.atomic import write_json, write_npz, write_text
from flow2stereo_tf.data.io import write_disp_png, write_flow_png, write_image
from flow2stereo_tf.data.synthetic.render import (
    Correspondence,
    View,
    correspondence,
    correspondence_at,
    correspondence_full,
    render_view,
)
from flow2stereo_tf.data.synthetic.scene import (
    LAYOUTS,
    NUM_FRAMES,
    PRESETS,
    REFERENCE_FRAME,
    Scene,
    WorldOptions,
    make_scene,
    world_options,
)
from flow2stereo_tf.data.synthetic.stats import frame_statistics, merge_statistics
from flow2stereo_tf.errors import ConfigError, DataError
from flow2stereo_tf.storage.names import WORLD_FILENAME

DEFAULT_SIZE = (128, 384)
# First frames of the 4-view training samples (t, t+1) that do not touch frames 9-12.
SAMPLE_FRAMES = tuple(t for t in range(NUM_FRAMES - 1) if t + 1 < 9 or t > 12)
CORRESPONDENCE_MODES = ("all", "first", "none")
# How the training frames are stored: KITTI's multi-view tree, or data/stereo_folders' layout.
SEQUENCES_DIR = "sequences"
KITTI_GT_DIRS = ("flow_occ", "flow_noc", "disp_occ_0", "disp_noc_0", "disp_occ_1", "disp_noc_1",
                 "obj_map")
# The four views of a sample starting at frame t: I1 = left t, I2 = right t, I3 = left t+1, I4 = right t+1.
SAMPLE_VIEWS = ((0, 0), (1, 0), (0, 1), (1, 1))  # (camera, frame offset)


def sample_frames(mode: str) -> Tuple[int, ...]:
    """First frames whose 12 correspondence maps are written: all 15, the first one, or none."""
    if mode not in CORRESPONDENCE_MODES:
        raise ConfigError(f"correspondences must be one of {CORRESPONDENCE_MODES}, got {mode!r}")
    return {"all": SAMPLE_FRAMES, "first": SAMPLE_FRAMES[:1], "none": ()}[mode]


def scene_rng(seed: int, index: int) -> np.random.Generator:
    """Scene ``index``'s generator: independent of how many scenes or workers there are."""
    return np.random.default_rng([int(seed), int(index)])


def sample_correspondences(scene: Scene, t: int, views: Optional[Dict] = None) -> Dict[str, np.ndarray]:
    """The npz content of the 4-view sample starting at frame t (see module docstring).

    views: optional cache {(camera, frame): View}; missing views are rendered.
    """
    views = {} if views is None else views
    keys = [(cam, t + dt) for cam, dt in SAMPLE_VIEWS]
    for key in keys:
        if key not in views:
            views[key] = render_view(scene, *key)
    out = {f"image_{i + 1}": views[k].image for i, k in enumerate(keys)}
    for i, src in enumerate(keys):
        for j, dst in enumerate(keys):
            if i != j:
                c = correspondence_full(scene, src, dst, views[src])
                out[f"flow_{i + 1}_{j + 1}"] = c.flow.astype(np.float32)
                out[f"valid_{i + 1}_{j + 1}"] = c.valid
    return out


def benchmark_ground_truth(scene: Scene, views: Optional[Dict] = None) -> Dict[str, np.ndarray]:
    """KITTI 2015 GT of left frame 10 (flow to 11, disparities of 10 and of 11 mapped to 10).

    Returns flow [H, W, 2], flow_occ/flow_noc [H, W] bool, disp0/disp1 [H, W] with
    disp{0,1}_occ / disp{0,1}_noc, obj_map [H, W] uint8.  'occ' = GT exists (the point is
    in front of the camera, also when occluded or outside the image); 'noc' = visible and
    inside the other image(s).
    """
    views = {} if views is None else views
    t0, t1 = REFERENCE_FRAME, REFERENCE_FRAME + 1
    if (0, t0) not in views:
        views[(0, t0)] = render_view(scene, 0, t0)
    ref = views[(0, t0)]
    fl = correspondence_full(scene, (0, t0), (0, t1), ref)
    st0 = correspondence_full(scene, (0, t0), (1, t0), ref)
    st1 = correspondence_full(scene, (0, t0), (1, t1), ref)
    cam = scene.camera
    with np.errstate(divide="ignore"):
        disp1 = cam.focal * cam.baseline / fl.depth  # disparity at frame 11 of each frame-10 pixel
    disp0 = -st0.flow[..., 0]
    return dict(flow=fl.flow, flow_occ=fl.defined, flow_noc=fl.valid,
                disp0=disp0, disp0_occ=st0.defined, disp0_noc=st0.valid,
                disp1=np.where(fl.defined, disp1, 0.0), disp1_occ=fl.defined & (disp1 < 256),
                disp1_noc=fl.valid & st1.valid & (disp1 < 256),
                obj_map=np.clip(ref.object_id, 0, 255).astype(np.uint8))


def training_sequences() -> Tuple[Tuple[int, ...], ...]:
    """The runs of consecutive frames the training samples use: (0..8), (13..20).

    The folders layout writes one sequence per run, so its consecutive-frame samples are
    exactly SAMPLE_FRAMES (frames 10/11, the benchmark pair, never become training data).
    """
    runs: List[List[int]] = []
    for t in SAMPLE_FRAMES:
        if runs and runs[-1][-1] == t:
            runs[-1].append(t + 1)
        else:
            runs.append([t, t + 1])
    return tuple(tuple(r) for r in runs)


def sequence_name(scene: str, frames: Sequence[int]) -> str:
    """``SSSSSS_AA-BB``: the folder of one training run of a scene in the folders layout."""
    return f"{scene}_{frames[0]:02d}-{frames[-1]:02d}"


def _paths(root: str, layout: str = "kitti") -> Dict[str, str]:
    mv = os.path.join(root, "data_scene_flow_multiview", "training")
    tr = os.path.join(root, "data_scene_flow", "training")
    p = {"tr_2": os.path.join(tr, "image_2"), "tr_3": os.path.join(tr, "image_3"),
         "corr": os.path.join(root, "correspondences")}
    if layout == "folders":
        p["sequences"] = os.path.join(root, SEQUENCES_DIR)
    else:
        p.update({"mv_2": os.path.join(mv, "image_2"), "mv_3": os.path.join(mv, "image_3")})
    p.update({d: os.path.join(tr, d) for d in KITTI_GT_DIRS})
    return p


def _write_training_frames(p: Dict[str, str], name: str, views: Dict, layout: str) -> None:
    if layout == "kitti":
        for t in range(NUM_FRAMES):
            write_image(os.path.join(p["mv_2"], f"{name}_{t:02d}.png"), views[(0, t)].image)
            write_image(os.path.join(p["mv_3"], f"{name}_{t:02d}.png"), views[(1, t)].image)
        return
    for frames in training_sequences():
        folder = os.path.join(p["sequences"], sequence_name(name, frames))
        for cam, side in ((0, "left"), (1, "right")):
            os.makedirs(os.path.join(folder, side), exist_ok=True)
            for t in frames:
                write_image(os.path.join(folder, side, f"{t:02d}.png"), views[(cam, t)].image)


def _write_scene(root: str, index: int, seed: int, size: Tuple[int, int], options: WorldOptions,
                 corr_mode: str, layout: str = "kitti") -> Dict[str, object]:
    """Render scene ``index`` and write all its files; returns its frame statistics + timings."""
    start = time.perf_counter()
    p = _paths(root, layout)
    scene = make_scene(scene_rng(seed, index), size, options)
    views = {(cam, t): render_view(scene, cam, t) for t in range(NUM_FRAMES) for cam in (0, 1)}
    name = f"{index:06d}"
    _write_training_frames(p, name, views, layout)
    for t in (REFERENCE_FRAME, REFERENCE_FRAME + 1):
        write_image(os.path.join(p["tr_2"], f"{name}_{t}.png"), views[(0, t)].image)
        write_image(os.path.join(p["tr_3"], f"{name}_{t}.png"), views[(1, t)].image)
    gt = benchmark_ground_truth(scene, views)
    f10 = f"{name}_{REFERENCE_FRAME}.png"
    write_flow_png(os.path.join(p["flow_occ"], f10), gt["flow"], gt["flow_occ"])
    write_flow_png(os.path.join(p["flow_noc"], f10), gt["flow"], gt["flow_noc"])
    write_disp_png(os.path.join(p["disp_occ_0"], f10), gt["disp0"], gt["disp0_occ"])
    write_disp_png(os.path.join(p["disp_noc_0"], f10), gt["disp0"], gt["disp0_noc"])
    write_disp_png(os.path.join(p["disp_occ_1"], f10), gt["disp1"], gt["disp1_occ"])
    write_disp_png(os.path.join(p["disp_noc_1"], f10), gt["disp1"], gt["disp1_noc"])
    write_image(os.path.join(p["obj_map"], f10), gt["obj_map"])
    for t in sample_frames(corr_mode):
        write_npz(os.path.join(p["corr"], f"{name}_{t:02d}.npz"), sample_correspondences(scene, t, views))
    ref = views[(0, REFERENCE_FRAME)]
    stats = frame_statistics(gt["flow"], gt["flow_occ"], gt["flow_noc"], gt["disp0"], gt["disp0_occ"],
                             gt["disp0_noc"], gt["obj_map"], ref.image, ref.textureless)
    stats["objects"] = scene.num_objects
    stats["seconds"] = time.perf_counter() - start
    return stats


def _write_scene_args(args):
    return _write_scene(*args)


def _disk_bytes(root: str) -> Dict[str, int]:
    out = {}
    for part in ("data_scene_flow_multiview", SEQUENCES_DIR, "data_scene_flow", "correspondences"):
        if not os.path.isdir(os.path.join(root, part)):
            continue
        total = 0
        for dirpath, _, files in os.walk(os.path.join(root, part)):
            total += sum(os.path.getsize(os.path.join(dirpath, f)) for f in files)
        out[part] = total
    return out


def _check_args(scenes, size, seed, workers) -> Tuple[int, int]:
    if not isinstance(scenes, (int, np.integer)) or scenes < 1:
        raise ConfigError(f"scenes must be a positive integer, got {scenes!r}")
    if scenes > 1_000_000:
        raise ConfigError(f"scenes must be < 1000000 (6-digit KITTI names), got {scenes}")
    try:
        h, w = (int(v) for v in size)
    except (TypeError, ValueError):
        raise ConfigError(f"size must be (height, width), got {size!r}") from None
    if not (16 <= h <= 4096 and 16 <= w <= 4096):
        raise ConfigError(f"size must be between 16 and 4096 pixels per side, got {h}x{w}")
    if not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ConfigError(f"seed must be a non-negative integer, got {seed!r}")
    if not isinstance(workers, (int, np.integer)) or workers < 1:
        raise ConfigError(f"workers must be a positive integer, got {workers!r}")
    return h, w


# Written first and removed last: a folder holding it is an interrupted render of ours.
PARTIAL_MARKER = ".rendering"
# Everything render_world writes at the top of its folder (and all --overwrite deletes).
WORLD_ENTRIES = ("data_scene_flow_multiview", SEQUENCES_DIR, "data_scene_flow", "correspondences",
                 WORLD_FILENAME, PARTIAL_MARKER)


def prepare_world_dir(out_dir: str, overwrite: bool = False) -> None:
    """Make ``out_dir`` ready for a new world, so that old scenes never mix with new ones.

    An empty or missing folder, or an interrupted render (``.rendering`` without
    ``world.json``), is used as is (the latter cleared).  A folder with a finished
    world is replaced only with ``overwrite``; then only the world's own entries
    (WORLD_ENTRIES) are deleted.  Any other non-empty folder is refused, with or
    without ``overwrite``: nothing is ever deleted from a folder that is not a world.
    """
    if os.path.exists(out_dir) and not os.path.isdir(out_dir):
        raise ConfigError(f"output folder is an existing file: {out_dir}")
    entries = sorted(os.listdir(out_dir)) if os.path.isdir(out_dir) else []
    ours = [e for e in entries if e in WORLD_ENTRIES]
    others = [e for e in entries if e not in WORLD_ENTRIES]
    if not entries:
        return
    finished = WORLD_FILENAME in entries
    if not finished and (others or PARTIAL_MARKER not in entries):
        shown = ", ".join((others or ours)[:3]) + (", ..." if len(entries) > 3 else "")
        raise ConfigError(f"{out_dir} is not empty and is not a synthetic world (no {WORLD_FILENAME}; "
                          f"it holds {shown}); choose a new or empty folder"
                          + ("; --overwrite deletes only a previous world" if overwrite else ""))
    if finished and not overwrite:
        try:
            with open(os.path.join(out_dir, WORLD_FILENAME), encoding="utf-8") as f:
                old = json.load(f)
            size = "x".join(map(str, old.get("size", [])))
            what = f"a synthetic world of {old.get('scenes')} scenes ({size})"
        except (OSError, ValueError, AttributeError):
            what = "a synthetic world"
        raise ConfigError(f"{out_dir} already holds {what}; pass --overwrite (overwrite=True) "
                          "to replace it, or choose a new folder")
    for entry in ours:
        path = os.path.join(out_dir, entry)
        if os.path.isdir(path) and not os.path.islink(path):
            shutil.rmtree(path)
        else:
            os.remove(path)


def render_world(out_dir: str, scenes: int = 20, size: Sequence[int] = DEFAULT_SIZE, seed: int = 0,
                 difficulty: str = "medium", correspondences: str = "first", workers: int = 1,
                 progress: bool = False, overwrite: bool = False, layout: str = "kitti",
                 **options) -> Dict[str, object]:
    """Render ``scenes`` scenes of 21 stereo frames into ``out_dir``.

    Args:
      out_dir: ROOT folder (created).
      size: (height, width) in pixels.
      difficulty: "easy", "medium" or "hard" preset; ``options`` override single knobs
        of :class:`WorldOptions` (e.g. ``noise=0.0``).
      correspondences: which 4-view samples get their 12 exact maps in ``correspondences/``:
        "all" (15 per scene), "first" (frames 0-1 only; the default, ~3.5 MB per scene at
        128x384) or "none".
      workers: processes rendering scenes in parallel (output does not depend on it).
      progress: show a tqdm bar.
      overwrite: replace a world already in ``out_dir`` (see :func:`prepare_world_dir`;
        a non-empty folder that is not a world is always refused).
      layout: how the training frames are stored: "kitti" (the KITTI 2015 multi-view tree,
        ``[data] dataset = synthetic``) or "folders" (``sequences/``, ``[data] dataset =
        folders``).  The evaluation tree, ground truth and correspondences are the same in both.
    Returns: the world.json content (parameters and statistics).
    Raises: ConfigError for bad arguments, DataError when a file cannot be written.
    """
    h, w = _check_args(scenes, size, seed, workers)
    if layout not in LAYOUTS:
        raise ConfigError(f"layout must be one of {LAYOUTS}, got {layout!r}")
    opts = world_options(difficulty, **options)
    sample_frames(correspondences)  # validates the mode
    try:
        return _render(out_dir, scenes, (h, w), seed, difficulty, opts, correspondences, workers,
                       progress, overwrite, layout)
    except OSError as e:  # /proc, /sys, a full disk, a read-only mount: one line, not a traceback
        where = f" ({e.filename})" if e.filename else ""
        raise DataError(f"cannot write the world into {out_dir}: {e.strerror or e}{where}") from None


def _render(out_dir: str, scenes: int, size: Tuple[int, int], seed: int, difficulty: str,
            opts: WorldOptions, correspondences: str, workers: int, progress: bool, overwrite: bool,
            layout: str) -> Dict[str, object]:
    h, w = size
    prepare_world_dir(out_dir, overwrite)
    for path in _paths(out_dir, layout).values():
        os.makedirs(path, exist_ok=True)
    marker = os.path.join(out_dir, PARTIAL_MARKER)
    write_text(marker, "flow2stereo make-synthetic is writing (or was interrupted writing) this world\n")

    start = time.perf_counter()
    jobs = [(out_dir, i, seed, (h, w), opts, correspondences, layout) for i in range(scenes)]
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=scenes, unit="scene", desc="make-synthetic")
    results: List[Dict[str, object]] = []
    if workers == 1:
        for job in jobs:
            results.append(_write_scene(*job))
            bar is not None and bar.update(1)
    else:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            for r in pool.map(_write_scene_args, jobs):
                results.append(r)
                bar is not None and bar.update(1)
    if bar is not None:
        bar.close()
    elapsed = time.perf_counter() - start

    summary = merge_statistics(results)
    summary["objects_per_scene"] = round(float(np.mean([r["objects"] for r in results])), 2)
    world = dict(
        format="flow2stereo-synthetic-1", layout=layout, seed=int(seed), scenes=int(scenes), size=[h, w],
        frames=NUM_FRAMES, focal=opts.focal * w, baseline=opts.baseline,
        principal_point=[(w - 1) / 2.0, (h - 1) / 2.0], difficulty=difficulty,
        options=dataclasses.asdict(opts), correspondences=correspondences,
        sample_frames=list(sample_frames(correspondences)),
        render_seconds=round(elapsed, 2), workers=int(workers),
        scene_seconds_mean=round(float(np.mean([r["seconds"] for r in results])), 3),
        statistics=summary)
    world["disk_bytes"] = _disk_bytes(out_dir)
    write_json(os.path.join(out_dir, WORLD_FILENAME), world, indent=2, allow_nan=True)
    os.remove(marker)
    return world


def read_world(root: str) -> Dict[str, object]:
    """The world.json of a rendered world (DataError if missing)."""
    path = os.path.join(root, WORLD_FILENAME)
    if not os.path.isfile(path):
        raise DataError(f"not a synthetic world (no world.json): {root}")
    with open(path, encoding="utf-8") as f:
        return json.load(f)


__all__ = ["render_world", "make_scene", "world_options", "WorldOptions", "PRESETS", "render_view",
           "correspondence", "correspondence_at", "correspondence_full", "sample_correspondences",
           "benchmark_ground_truth", "sample_frames", "scene_rng", "read_world", "prepare_world_dir",
           "View", "Correspondence", "Scene", "DEFAULT_SIZE", "SAMPLE_FRAMES", "NUM_FRAMES"]
