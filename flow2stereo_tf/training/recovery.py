"""What the training loop does when something outside the model fails, so no work is lost.

* **An unfinished save** (a kill -9 or a second Ctrl-C while TF wrote
  ``ckpt-<n>_temp/``, as large as the model): :func:`remove_unfinished_saves` deletes
  those folders when a run starts; it runs only under the run folder's lock
  (folder_lock.py), so no live writer owns them.
* **A damaged newest checkpoint** (a crash or a full disk while it was written):
  :func:`set_aside_damaged` renames its files to ``*.damaged`` and points the
  ``checkpoint`` state file at the newest intact one, which the run resumes from.
* **A full disk while saving**: :func:`save_checkpoint` removes the partial
  ``ckpt-<n>_temp/`` folder and files and raises a one-line CheckpointError; the
  previous checkpoint stays the latest.
* **An input file that cannot be read** (a PNG or teacher targets file damaged after the
  up-front checks passed, see ``data/pipeline.FULL_DECODE_MAX_FILES``):
  :func:`input_failure` saves the steps done since the last checkpoint and returns
  a DataError naming the file (tf.data's own error names none).
"""
from __future__ import annotations

import errno
import glob
import os
import shutil
from typing import Callable, Optional

import tensorflow as tf
from tensorflow.python.checkpoint import checkpoint_management

from flow2stereo_tf.errors import CheckpointError, DataError, tf_error_text
from flow2stereo_tf.storage.checkpoints import newest_intact_checkpoint, temp_checkpoint_folders
from flow2stereo_tf.storage.names import DAMAGED_SUFFIX, TEMP_SUFFIX

# What tf.data raises for a file it cannot read: decode_png's "Invalid PNG data" and a read
# past the end (InvalidArgument), a CRC mismatch (DataLoss), a deleted file (NotFound), and
# an exception inside a numpy_function reader such as the targets' (Unknown).
INPUT_ERRORS = (tf.errors.InvalidArgumentError, tf.errors.DataLossError,
                tf.errors.NotFoundError, tf.errors.UnknownError)


def remove_unfinished_saves(ckpt_dir: str, log: Callable[[str], None]) -> list:
    """Delete the ``ckpt-<n>_temp/`` folders of writers that died mid-save; returns them.

    Only for the holder of the run folder's lock: a live writer's folder would go too.
    """
    removed = temp_checkpoint_folders(ckpt_dir)
    for folder in removed:
        size = sum(os.path.getsize(os.path.join(d, f)) for d, _, files in os.walk(folder)
                   for f in files)
        shutil.rmtree(folder)
        log(f"removed {folder} ({size / 2**20:.1f} MiB), the unfinished save of a run that "
            "stopped while writing it")
    return removed


def set_aside_damaged(ckpt_dir: str, log: Callable[[str], None]) -> Optional[str]:
    """Before resuming: set aside every checkpoint newer than the newest intact one.

    Their files are renamed to ``*.damaged`` (kept for inspection, invisible to TF) and
    the ``checkpoint`` state file is rewritten to list the intact ones, so that a
    CheckpointManager built afterwards resumes from, reports and rotates the intact
    checkpoint.  Returns its prefix (None for a folder without checkpoints).

    Raises:
      CheckpointError: every checkpoint is damaged (nothing is renamed then).
    """
    if not os.path.isdir(ckpt_dir):
        return None
    intact, damaged = newest_intact_checkpoint(ckpt_dir)
    if not damaged:
        return intact
    if intact is None:
        raise CheckpointError(
            f"every checkpoint in {ckpt_dir} is damaged (" + "; ".join(
                f"{os.path.basename(p)}: {why}" for p, why in damaged) +
            "); move the folder away to start afresh")
    for prefix, why in damaged:
        for path in glob.glob(glob.escape(prefix) + ".*"):
            if not path.endswith(DAMAGED_SUFFIX):
                os.replace(path, path + DAMAGED_SUFFIX)
        log(f"warning: checkpoint {prefix} is damaged ({why}); its files are renamed to "
            f"*{DAMAGED_SUFFIX} and the run resumes from the newest intact one, {intact}")
    def norm(p):
        return os.path.normpath(os.path.join(ckpt_dir, p))

    state = tf.train.get_checkpoint_state(ckpt_dir)
    gone = {norm(p) for p, _ in damaged}
    paths = list(state.all_model_checkpoint_paths) if state else []
    stamps = list(state.all_model_checkpoint_timestamps) if state else []
    if len(stamps) != len(paths):
        stamps = [None] * len(paths)
    kept = [(p, t) for p, t in zip(paths, stamps) if norm(p) not in gone]
    if norm(intact) not in {norm(p) for p, _ in kept}:
        kept.append((intact, None))
    times = [t for _, t in kept]
    # What tf.compat.v1.train.update_checkpoint_state calls, without its deprecation warning.
    checkpoint_management.update_checkpoint_state_internal(
        ckpt_dir, intact, all_model_checkpoint_paths=[p for p, _ in kept], save_relative_paths=True,
        all_model_checkpoint_timestamps=None if None in times else times,
        last_preserved_timestamp=state.last_preserved_timestamp if state else None)
    return intact


def save_checkpoint(manager: tf.train.CheckpointManager, step: int, name: str) -> str:
    """``manager.save(checkpoint_number=step)``; a failed write becomes a one-line CheckpointError.

    On failure (disk full, an I/O error) the partial ``<name>-<step>_temp/`` folder and any
    ``<name>-<step>.*`` file are removed, so the disk is not left full and the previous
    checkpoint stays the latest one.
    """
    prefix = os.path.join(manager.directory, f"{name}-{int(step)}")
    try:
        return manager.save(checkpoint_number=int(step))
    except (OSError, tf.errors.OpError) as e:
        shutil.rmtree(prefix + TEMP_SUFFIX, ignore_errors=True)
        if prefix not in manager.checkpoints:  # never an older, complete checkpoint of this step
            for path in glob.glob(glob.escape(prefix) + ".*"):
                os.remove(path)
        full = (getattr(e, "errno", None) == errno.ENOSPC
                or isinstance(e, tf.errors.ResourceExhaustedError) or "No space left" in str(e))
        reason = e.strerror if isinstance(e, OSError) and e.strerror else tf_error_text(e)
        previous = manager.latest_checkpoint
        raise CheckpointError(
            f"cannot save checkpoint {os.path.basename(prefix)} in {manager.directory}: "
            f"{'disk full: ' if full else ''}{reason}; its partial files are removed; "
            + (f"the previous checkpoint {previous} is intact and is where a rerun resumes"
               if previous else "no earlier checkpoint exists")) from None


def input_failure(error: Exception, task, manager: tf.train.CheckpointManager, step: int,
                  saved_at: Optional[int], name: str) -> DataError:
    """The DataError for a batch of step ``step`` (0-based) that could not be loaded.

    The ``step`` updates done are saved first (``<name>-<step>``, unless that checkpoint
    exists); then ``task.find_unreadable_input()`` names the file.
    """
    kept = manager.latest_checkpoint
    if step > 0 and saved_at != step:
        kept = save_checkpoint(manager, step, name)
    what = (task.find_unreadable_input()
            or (str(error) if isinstance(error, DataError) else
                f"a training input cannot be read ({tf_error_text(error)})"))
    done = (f"the {step} steps done are in {kept}; fix or remove the file and rerun to resume"
            if kept else "no checkpoint had been written yet")
    return DataError(f"{what.splitlines()[0]} (loading the batch of step {step + 1}); {done}")
