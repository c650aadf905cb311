"""The oracle student's targets: a synthetic world's exact correspondences as teacher targets.

The oracle student is stage 2 as shipped (paper Sec. 4.2, L_s of Eq. 17, the same proxy tasks),
except that its targets w~_i->j are the world's exact maps and its confidence maps M~_i->j are
the exact visibility (the surface point of a pixel of view i is seen in view j and lands inside
it), for the 12 pairs of every training sample.  It bounds what the procedure can learn from
perfect targets at a given scale.  The files use the teacher-target format of
``training/stage2/targets.py``, so ``[self_supervision] targets_dir`` reads them unchanged.

The world is re-drawn from its ``world.json`` (seed, size, options) and each sample's four views
are rendered again; they must equal the images on disk, or the world was written by other code.
"""
from __future__ import annotations

import dataclasses
from typing import Callable, Dict, Iterable, Optional

import numpy as np

from flow2stereo_tf.data.io import read_image
from flow2stereo_tf.data.synthetic import read_world, sample_correspondences, scene_rng
from flow2stereo_tf.data.synthetic.scene import Scene, WorldOptions, make_scene
from flow2stereo_tf.errors import DataError
from flow2stereo_tf.made_by import differences, made_by
from flow2stereo_tf.training.stage2.targets import (
    is_complete,
    read_meta,
    sample_size,
    targets_path,
    write_targets_file,
)
from flow2stereo_tf.views import PAIRS, flow_key

ORACLE_TEACHER = "ground truth (non-occluded maps, visibility as confidence)"


def world_options_of(world: dict) -> WorldOptions:
    """The WorldOptions a world.json was rendered with (JSON lists back to tuples)."""
    names = {f.name for f in dataclasses.fields(WorldOptions)}
    values = {k: tuple(v) if isinstance(v, list) else v
              for k, v in world["options"].items() if k in names}
    return WorldOptions(**values)


def world_scene(world: dict, scene: str) -> Scene:
    """Scene ``scene`` (its 6-digit name) of a rendered world, drawn again from the world's seed."""
    return make_scene(scene_rng(world["seed"], int(scene)), tuple(world["size"]),
                      world_options_of(world))


def ground_truth_targets(scene: Scene, frame: int):
    """({pair: flow [H,W,2] float32}, {pair: visible [H,W] bool}, [4 images uint8 [H,W,3]]) of
    the 4-view sample starting at ``frame``; the flow is 0 where the point is not visible."""
    corr = sample_correspondences(scene, frame)
    flows, masks = {}, {}
    for i, j in PAIRS:
        valid = corr[f"valid_{i}_{j}"]
        flows[(i, j)] = np.where(valid[..., None], corr[flow_key((i, j))], 0.0).astype(np.float32)
        masks[(i, j)] = valid
    return flows, masks, [corr[f"image_{k}"] for k in (1, 2, 3, 4)]


def write_ground_truth_targets(world_root: str, samples: Iterable, out_dir: str,
                               log: Optional[Callable[[str], None]] = None) -> Dict[str, int]:
    """One teacher-target file per training sample of a synthetic world, from its exact maps.

    Each file records ``made_by`` (no model; the settings name the ground truth; the four
    images by content), as generate-targets' files do.  Resumable: a complete file with that
    record is skipped, one made otherwise (a teacher, other frames) is written again.
    DataError if a re-rendered view differs from the image on disk.
    Returns {"written", "skipped", "confident_share_permille"}.
    """
    world = read_world(world_root)
    scenes: Dict[str, Scene] = {}
    written = skipped = 0
    confident = total = 0
    for sample in samples:
        path = targets_path(out_dir, sample.name)
        record = made_by(None, {"targets": ORACLE_TEACHER}, sample.paths)
        if is_complete(path, *sample_size(sample)) and not differences(read_meta(path).get("made_by"), record):
            skipped += 1
            continue
        if sample.scene not in scenes:
            scenes[sample.scene] = world_scene(world, sample.scene)
        flows, masks, images = ground_truth_targets(scenes[sample.scene], sample.frame)
        for k, (image, file) in enumerate(zip(images, sample.paths)):
            if not np.array_equal(image, read_image(file)):
                raise DataError(f"view {k + 1} of sample {sample.name} rendered again differs from "
                                f"{file}: the world at {world_root} was written by other code")
        write_targets_file(path, flows, masks, meta={
            "sample": sample.name, "teacher": ORACLE_TEACHER, "made_by": record})
        written += 1
        confident += sum(int(m.sum()) for m in masks.values())
        total += sum(m.size for m in masks.values())
    if log:
        log(f"ground-truth targets: {written} written, {skipped} already complete -> {out_dir}")
    return {"written": written, "skipped": skipped,
            "confident_share_permille": round(1000 * confident / total) if total else None}
