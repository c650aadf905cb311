"""The synthetic world of a CPU-scale experiment: rendered once, reused while world.json exists."""
from __future__ import annotations

import os
from typing import Optional

from flow2stereo_tf.data.synthetic.dataset import render_world
from flow2stereo_tf.demo.logger import Log
from flow2stereo_tf.storage.names import WORLD_FILENAME
from flow2stereo_tf.training.recipes import CpuScale


def world_exists(world: str) -> bool:
    """A world is complete once its world.json is written (the renderer writes it last)."""
    return os.path.isfile(os.path.join(world, WORLD_FILENAME))


def ensure_world(world: str, scale: CpuScale, seed: int, correspondences: str = "first",
                 workers: int = 1, log: Optional[Log] = None) -> str:
    """Render ``scale``'s world into ``world`` unless it is there; returns ``world``.

    ``correspondences``: "first" keeps each scene's exact 12 maps (the diagnostics read them),
    "none" renders only what training and evaluation read.
    """
    if world_exists(world):
        if log:
            log(f"world exists: {world}")
        return world
    h, w = scale.world_size
    if log:
        log(f"rendering {scale.scenes} scenes {h}x{w} ({scale.difficulty}) -> {world}")
    render_world(world, scenes=scale.scenes, size=scale.world_size, seed=seed,
                 difficulty=scale.difficulty, correspondences=correspondences, workers=workers,
                 progress=True)
    return world
