"""What a run folder must agree with before training continues it: its stage, its step, its config.

Checked under the run folder's lock and before the model is built, so a refused command has
trained nothing and changed nothing (config.ini and compute.json stay as they were).
"""
from __future__ import annotations

import os
from typing import Callable, Optional

import tensorflow as tf

from flow2stereo_tf.config import CONFIG_FILENAME, Config
from flow2stereo_tf.errors import ConfigError
from flow2stereo_tf.storage.checkpoints import checkpoint_number

_ROLE = {1: "teacher", 2: "student"}


def saved_config(run_folder: str) -> Optional[Config]:
    """The config.ini a run folder holds, or None (none, or one that no longer reads)."""
    path = os.path.join(run_folder, CONFIG_FILENAME)
    if not os.path.isfile(path):
        return None
    try:
        return Config.from_ini(path)
    except Exception:  # an unreadable old file is simply replaced
        return None


def check_run_folder(run_folder: str, ckpt_dir: str, config: Config) -> None:
    """ConfigError (one line) when ``config`` cannot continue the run in ``run_folder``:

    * its checkpoints are of the other stage (a stage-2 config run into a teacher's folder would
      continue the teacher's weights and Adam state as a student);
    * its latest checkpoint is past ``[train] steps`` (``--steps 3`` on a run at step 8 would
      train nothing and record ``steps = 3``).
    """
    latest = tf.train.latest_checkpoint(ckpt_dir) if os.path.isdir(ckpt_dir) else None
    step = checkpoint_number(latest) if latest else None
    if step is None:
        return
    old = saved_config(run_folder)
    stage = config.train.stage
    if old is not None and old.train.stage != stage:
        raise ConfigError(
            f"run folder {run_folder} holds a stage-{old.train.stage} ({_ROLE[old.train.stage]}) run at "
            f"step {step}; a stage-{stage} ({_ROLE[stage]}) config cannot continue it: train into "
            "another --out")
    if step > config.train.steps:
        raise ConfigError(
            f"run folder {run_folder} is at step {step}, past [train] steps = {config.train.steps}: "
            f"nothing to train; give --steps {step} or more to continue it (nothing was changed)")


def warn_if_config_changed(run_folder: str, config: Config, log: Callable[[str], None]) -> None:
    """Log the keys of a resumed run's config that differ (other than the step count)."""
    old = saved_config(run_folder)
    if old is None:
        return
    old_values, new = old.as_dict(), config.as_dict()
    diffs = [f"{s}.{k}: {old_values[s][k]!r} -> {v!r}" for s in new for k, v in new[s].items()
             if s in old_values and old_values[s].get(k) != v and (s, k) != ("train", "steps")]
    if diffs:
        log("warning: the config differs from the one saved in this run folder: " + "; ".join(diffs))
