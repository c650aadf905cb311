"""What a run folder must agree with before training continues it: its stage, its step, its config.

Checked under the run folder's lock and before the model is built, so a refused command has
trained nothing and changed nothing (config.ini, compute.json and the result stay as they were).
The config beside a checkpoint must say how that checkpoint was trained: a resume (or a rerun
with nothing left to train) whose config differs in a key that changes what the checkpoints
are is refused, naming the keys; only the keys of :data:`MAY_CHANGE_ON_RESUME` may differ.
"""
from __future__ import annotations

import json
import os
from typing import Dict, List, Optional

import tensorflow as tf

from flow2stereo_tf.config import CONFIG_FILENAME, Config
from flow2stereo_tf.errors import ConfigError
from flow2stereo_tf.storage.checkpoints import checkpoint_number
from flow2stereo_tf.storage.names import COMPUTE_FILENAME

__all__ = ["MAY_CHANGE_ON_RESUME", "saved_config", "trained_settings", "changed_settings", "check_run_folder"]

_ROLE = {1: "teacher", 2: "student"}

# How long a run goes, how often it saves and logs, and how a batch is split in memory (the
# same update): a resume may change these; every other key changes what the checkpoints are.
# A whole section is named by "section.*" ([eval] is not used by training).
MAY_CHANGE_ON_RESUME = ("train.steps", "train.checkpoint_every", "train.keep_checkpoints", "train.log_every",
                        "train.image_summary_every", "train.collective_timeout_s", "train.micro_batch_size",
                        "eval.*")


def saved_config(run_folder: str) -> Optional[Config]:
    """The config.ini a run folder holds, or None (none, or one that no longer reads)."""
    path = os.path.join(run_folder, CONFIG_FILENAME)
    if not os.path.isfile(path):
        return None
    try:
        return Config.from_ini(path)
    except Exception:  # an unreadable old file is simply replaced
        return None


def trained_settings(run_folder: str) -> Optional[Dict[str, Dict]]:
    """{section: {key: value}} of the config the run's checkpoints were trained with: the record
    in compute.json (kept apart from config.ini, so an edit of config.ini does not hide a change),
    else (a run from before that record) its config.ini; None when neither reads."""
    try:
        with open(os.path.join(run_folder, COMPUTE_FILENAME), encoding="utf-8") as f:
            recorded = json.load(f).get("config")
        if isinstance(recorded, dict):
            return recorded
    except (OSError, ValueError, AttributeError):
        pass
    old = saved_config(run_folder)
    return old.as_dict() if old is not None else None


def changed_settings(old: Dict[str, Dict], config: Config) -> List[str]:
    """``section.key: old -> new`` for each key of ``config`` whose value differs from ``old``
    (keys ``old`` does not hold, from a later version, are not compared) other than those of
    :data:`MAY_CHANGE_ON_RESUME`."""
    new = config.as_dict()
    return [f"{s}.{k}: {old[s][k]!r} -> {v!r}" for s in new for k, v in new[s].items()
            if k in old.get(s, {}) and old[s][k] != v
            and f"{s}.{k}" not in MAY_CHANGE_ON_RESUME and f"{s}.*" not in MAY_CHANGE_ON_RESUME]


def check_run_folder(run_folder: str, ckpt_dir: str, config: Config) -> Optional[int]:
    """The step of the run in ``run_folder`` (None: no checkpoint yet); ConfigError (one line)
    when ``config`` cannot continue it:

    * its checkpoints are of the other stage (a stage-2 config run into a teacher's folder would
      continue the teacher's weights and Adam state as a student);
    * ``config`` differs from the one its checkpoints were trained with in a key that a resume
      may not change (e.g. ``learning_rate``, also when edited in its config.ini);
    * its latest checkpoint is past ``[train] steps`` (``--steps 3`` on a run at step 8 would
      train nothing and record ``steps = 3``).
    """
    latest = tf.train.latest_checkpoint(ckpt_dir) if os.path.isdir(ckpt_dir) else None
    step = checkpoint_number(latest) if latest else None
    if step is None:
        return None
    old = trained_settings(run_folder)
    stage = config.train.stage
    old_stage = old.get("train", {}).get("stage") if old else None
    if old_stage is not None and old_stage != stage:
        raise ConfigError(
            f"run folder {run_folder} holds a stage-{old_stage} ({_ROLE.get(old_stage, '?')}) run at "
            f"step {step}; a stage-{stage} ({_ROLE[stage]}) config cannot continue it: train into "
            "another --out")
    changed = changed_settings(old, config) if old else []
    if changed:
        raise ConfigError(
            f"run folder {run_folder} was trained to step {step} with other settings ({'; '.join(changed)}): "
            "its checkpoints would no longer be what its config says; continue it with the values it "
            "was trained with, or train into another --out (nothing was changed)")
    if step > config.train.steps:
        raise ConfigError(
            f"run folder {run_folder} is at step {step}, past [train] steps = {config.train.steps}: "
            f"nothing to train; give --steps {step} or more to continue it (nothing was changed)")
    return step
