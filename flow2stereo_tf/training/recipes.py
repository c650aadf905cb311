"""The CPU-scale recipe: stage 1 and stage 2 on the synthetic world, sized for a 2-core CPU.

One recipe serves ``flow2stereo demo``, ``tools/reproduce_ablation.py`` and the tests, so they
train the same way; a :class:`CpuScale` only says how big (world, crops, steps).  The paper's
recipe is ``configs/*.ini`` as shipped (320x896 crops, GPUs; 400k teacher / 300k student steps,
TF1's numbers, since the paper gives none).

What the CPU scales change, and why (measurements in docs/reproduction.md):

* the learning rate starts at 3e-4 (the paper's 1e-4, halved every 50k steps, is for long
  runs) and halves at half the run, because a few hundred steps need a faster start;
* the teacher trains without occlusion masks for ``no_occlusion_steps`` (TF1 does >= 100k steps
  without them): with a poor flow, the forward-backward check marks most pixels occluded and
  L_p can fall into the all-occluded solution (L_p = 0);
* evaluation runs at ``CpuScale.eval_size``: (0, 0) = the world's own resolution rounded up to
  a multiple of 64 (``eval.height = eval.width = 0``), else that inference size, the flow resized
  back to the frame and rescaled (the size policy of KITTI's 375x1242 -> 384x1280).

The scale ``kitti_geometry`` has KITTI's geometry (the table above its entry in SCALES).
"""
from __future__ import annotations

import dataclasses
from typing import Dict, Optional, Tuple

from flow2stereo_tf.config import Config
from flow2stereo_tf.errors import ConfigError

Size = Tuple[int, int]


@dataclasses.dataclass(frozen=True)
class CpuScale:
    """How big a CPU-scale run is.  Steps and sizes only; the recipe is the functions below.

    ``world_size`` is the frame (H, W) the world is rendered at, ``crop`` the random training
    crop of it (stage 1 and 2), ``patch`` stage 2's proxy-task crop of the training crop,
    ``eval_size`` the inference size of evaluation and of the teacher's targets ((0, 0): the
    frame rounded up to a multiple of 64).
    """
    world_size: Size = (64, 192)
    scenes: int = 12
    difficulty: str = "medium"
    crop: Size = (64, 192)
    patch: Size = (48, 160)          # stage 2's proxy-task crop (paper 224x640 of 320x896)
    teacher_steps: int = 300
    student_steps: int = 60
    teacher_lr: float = 3e-4
    student_lr: float = 1e-4
    teacher_batch: int = 1
    student_batch: int = 2
    # Teacher steps trained without occlusion masks; None = all of them (see module doc).
    no_occlusion_steps: Optional[int] = None
    # Teacher step at which L_q / L_t join (when the base config weights them); the recorded
    # CPU ablation applies them from step 0, unlike the shipped KITTI configs.
    geometric_start_step: int = 0
    eval_size: Size = (0, 0)


SCALES: Dict[str, CpuScale] = {
    # a smoke test of the tools (seconds of training)
    "tiny": CpuScale(scenes=3, teacher_steps=6, student_steps=3),
    # ``flow2stereo demo --quick``
    "quick": CpuScale(scenes=3, teacher_steps=20, student_steps=8),
    # ``flow2stereo demo``
    "demo": CpuScale(scenes=12, teacher_steps=420, student_steps=100, student_batch=4),
    # ``tools/reproduce_ablation.py --scale short`` (the recorded run)
    "short": CpuScale(scenes=12, teacher_steps=300, student_steps=60),
    # ``tools/reproduce_ablation.py --scale cpu``
    "cpu": CpuScale(scenes=16, teacher_steps=500, student_steps=120),
    # ``tools/warm_teacher.py``: an L_p teacher trained long enough for accurate flows, in
    # TF1's two phases (no masks for the first half, then masks)
    "warm": CpuScale(scenes=16, teacher_steps=3000, no_occlusion_steps=1500, student_steps=1000),
}

# KITTI's geometry at the CPU scale: the ``warm`` recipe on a frame larger than its crop.
#
# | | frame | teacher crop | student patch | evaluation / teacher targets |
# |---|---|---|---|---|
# | KITTI (DDFlow) | 375x1242 | 320x896 (0.853 x 0.721) | 224x640 (0.700 x 0.714 of the crop) | 384x1280 |
# | ``kitti_geometry`` | 75x266 | 64x192 (0.853 x 0.722) | 45x136 (0.703 x 0.708 of the crop) | 64x256 |
#
# The frame keeps the crop / frame ratios of KITTI with the warm teacher's 64x192 crop (so the
# teacher costs what the warm one did); the world's focal length is 0.58 x width as KITTI's, so
# its motion in pixels is in proportion to the frame.  The student's patch is cut from the crop
# in DDFlow's proportion in rows as well as columns (its ``[distillation] target_h / target_w``
# = 224x640 of 320x896): a patch of all 64 rows would never cut a row, so never pose the
# occlusions at the top and bottom edges that the evaluation scores.  224 is not a multiple of 64
# either; the network's stride-2 'SAME' convolutions and the full-resolution resize treat such
# sizes as the original does (the TF1 parity tests at 96x320).  Evaluation and the teacher's
# targets run on the whole frame resized to a multiple of 64 and the flow resized back, as
# KITTI's 375x1242 -> 384x1280.  That is KITTI's ceiling (the nearest width would be 1216), a
# change of scale of x1.024 x x1.031; here the ceiling (128x320) would be x1.71 x x1.20, showing
# the network the scene far larger than in training and anisotropically (v3's down-scaling
# trains it on x0.5-x1.0), so the nearest multiples, 64x256 (x0.853 x x0.962), keep what KITTI's
# policy keeps: a small change of scale.  At this scale the row cut has a price: the network's
# stereo is best at the input height it trained on, so students of 45-row patches evaluated at 64
# rows lose visible accuracy that a 64-row patch keeps, and give up occluded gain with it
# (docs/reproduction.md, stage 2 in KITTI's geometry); the patch stays in DDFlow's proportion.
SCALES["kitti_geometry"] = dataclasses.replace(
    SCALES["warm"], world_size=(75, 266), crop=(64, 192), patch=(45, 136), eval_size=(64, 256),
    student_steps=300)


def get_scale(name: str) -> CpuScale:
    if name not in SCALES:
        raise ConfigError(f"unknown CPU scale {name!r}; one of {', '.join(sorted(SCALES))}")
    return SCALES[name]


def decay_steps(steps: int) -> int:
    """The recipe's learning-rate schedule: the rate halves at half the run."""
    return max(steps // 2, 1)


def run_length(steps: int) -> dict:
    """Overrides that make a CPU-scale run ``steps`` long, its decay at half the run."""
    return {"train.steps": steps, "train.decay_steps": decay_steps(steps)}


def _cadence(steps: int) -> dict:
    """Checkpoint, log and image-summary intervals that scale with the run's length."""
    return {"train.checkpoint_every": max(steps // 4, 1), "train.log_every": max(steps // 20, 1),
            "train.image_summary_every": max(steps // 2, 1)}


def _common(scale: CpuScale, world: str, seed: int) -> dict:
    return {"data.dataset": "synthetic", "data.root": world, "data.splits": "training",
            "data.crop_height": scale.crop[0], "data.crop_width": scale.crop[1],
            "train.seed": seed, "eval.height": scale.eval_size[0],
            "eval.width": scale.eval_size[1]}


def teacher_config(scale: CpuScale, world: str, seed: int = 0,
                   base: Optional[Config] = None) -> Config:
    """Stage 1 at a CPU scale, on top of ``base`` (default: L_p alone, the default config).

    ``base`` carries the loss (e.g. ``configs/stage1_lp_lq_lt.ini`` for the ablation rows);
    this function sets only data, sizes, steps, learning rate and the mask phase.
    """
    if base is None:
        base = Config().override({"loss.weight_quadrilateral": 0.0, "loss.weight_triangle": 0.0})
    steps = scale.teacher_steps
    no_occ = steps if scale.no_occlusion_steps is None else scale.no_occlusion_steps
    overrides = _common(scale, world, seed)
    overrides.update({
        "train.stage": 1, "train.batch_size": scale.teacher_batch, **run_length(steps),
        "train.learning_rate": scale.teacher_lr,
        "train.no_occlusion_steps": no_occ,
        "train.geometric_start_step": scale.geometric_start_step,
    })
    overrides.update(_cadence(steps))
    return base.override(overrides)


def student_config(scale: CpuScale, world: str, teacher_dir: str, targets_dir: str,
                   seed: int = 0, base: Optional[Config] = None) -> Config:
    """Stage 2 at a CPU scale, initialised from and supervised by ``teacher_dir``.

    ``base`` carries the variant (``configs/stage2_v*.ini``; default: the default config, v3).
    The student's data stream uses ``seed + 1`` so it does not replay the teacher's crops.
    """
    base = base if base is not None else Config()
    steps = scale.student_steps
    overrides = _common(scale, world, seed + 1)
    overrides.update({
        "train.stage": 2, "train.batch_size": scale.student_batch, **run_length(steps),
        "train.learning_rate": scale.student_lr,
        "train.init_checkpoint": teacher_dir,
        "self_supervision.teacher_checkpoint": teacher_dir,
        "self_supervision.targets_mode": "offline", "self_supervision.targets_dir": targets_dir,
        "self_supervision.patch_height": scale.patch[0],
        "self_supervision.patch_width": scale.patch[1],
    })
    overrides.update(_cadence(steps))
    return base.override(overrides)
