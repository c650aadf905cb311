"""Checkpoints in a folder: their step numbers and prefixes, whether each reads back, and the
newest intact one (a crash or a full disk during a save leaves a damaged or unfinished one)."""
from __future__ import annotations

import os
import re
import warnings
from typing import List, Optional, Tuple

from flow2stereo_tf.errors import CheckpointError
from flow2stereo_tf.storage.names import CHECKPOINT_DIR, CHECKPOINT_NAME, TEMP_SUFFIX

__all__ = ["DamagedCheckpointWarning", "checkpoint_damage", "checkpoint_dir", "checkpoint_number",
           "checkpoint_prefix", "checkpoint_prefixes", "find_checkpoint_prefix",
           "newest_intact_checkpoint", "temp_checkpoint_folders"]


def checkpoint_number(prefix: str) -> Optional[int]:
    """The step of a CheckpointManager prefix or file name: ``.../ckpt-12`` (or ``ckpt-12.index``,
    ``ckpt-12_temp``) -> 12; None for a name without ``-<digits>``."""
    name = os.path.basename(os.path.normpath(str(prefix)))
    m = re.match(r"^(.+?)-(\d+)(?:\.index|\.data-\d+-of-\d+|" + TEMP_SUFFIX + r")?$", name)
    return int(m.group(2)) if m else None


def checkpoint_dir(run_folder: str) -> str:
    return os.path.join(run_folder, CHECKPOINT_DIR)


def checkpoint_prefix(folder: str, step: int) -> str:
    """The prefix CheckpointManager gives step ``step`` in ``folder`` (a checkpoints/ folder)."""
    return os.path.join(folder, f"{CHECKPOINT_NAME}-{int(step)}")


def checkpoint_prefixes(folder: str) -> List[str]:
    """The checkpoint prefixes (``<name>.index`` files) in a folder, newest first: by step
    number, then (for equal or no numbers) by time.  Unlike ``tf.train.latest_checkpoint``
    this needs no intact ``checkpoint`` state file."""
    def order(prefix):
        number = checkpoint_number(prefix)
        return (-1 if number is None else number, os.path.getmtime(prefix + ".index"))

    found = [os.path.join(folder, n[:-len(".index")]) for n in os.listdir(folder)
             if n.endswith(".index") and os.path.isfile(os.path.join(folder, n))]
    return sorted(found, key=order, reverse=True)


def checkpoint_damage(prefix: str) -> Optional[str]:
    """None when every tensor of checkpoint ``prefix`` reads back, else why not (one line).

    TF checks each tensor's CRC as it reads it; a truncated ``.data-*`` file gives
    "IndexError: Read less bytes than requested", a flipped bit a DataLossError.
    """
    import tensorflow as tf  # here only: the renderer and the tools import the names above
    try:
        reader = tf.train.load_checkpoint(prefix)
        for name in reader.get_variable_to_shape_map():
            reader.get_tensor(name)
    except Exception as e:  # IndexError, tf.errors.OpError, ValueError: all mean unreadable
        lines = str(e).strip().splitlines()
        return f"{type(e).__name__}: {lines[0][:200] if lines else ''}".rstrip(": ")
    return None


def newest_intact_checkpoint(folder: str) -> Tuple[Optional[str], list]:
    """(the newest intact prefix in ``folder`` or None, [(newer damaged prefix, why), ...])."""
    damaged = []
    for prefix in checkpoint_prefixes(folder):
        why = checkpoint_damage(prefix)
        if why is None:
            return prefix, damaged
        damaged.append((prefix, why))
    return None, damaged


class DamagedCheckpointWarning(UserWarning):
    """The newest checkpoint of a folder cannot be read back; an older intact one is used."""


def find_checkpoint_prefix(path: str) -> Optional[str]:
    """The newest intact checkpoint prefix of a run folder or a CheckpointManager folder, if any.

    A newer checkpoint that cannot be read back (a crash or a full disk during its write)
    is skipped with a :class:`DamagedCheckpointWarning`; CheckpointError if all are damaged.
    """
    for folder in (checkpoint_dir(path), path):
        if not os.path.isdir(folder):
            continue
        prefix, damaged = newest_intact_checkpoint(folder)
        for bad, why in damaged:
            if prefix:
                warnings.warn(f"checkpoint {bad} is damaged ({why}); using the newest intact "
                              f"one, {prefix}", DamagedCheckpointWarning, stacklevel=2)
        if prefix is None and damaged:
            raise CheckpointError(f"every checkpoint in {folder} is damaged: " + "; ".join(
                f"{os.path.basename(b)} ({why})" for b, why in damaged))
        if prefix:
            return prefix
    return None


def temp_checkpoint_folders(folder: str) -> List[str]:
    """The ``ckpt-<step>_temp/`` folders of unfinished saves in a checkpoints folder."""
    if not os.path.isdir(folder):
        return []
    return sorted(os.path.join(folder, n) for n in os.listdir(folder)
                  if n.startswith(CHECKPOINT_NAME + "-") and n.endswith(TEMP_SUFFIX)
                  and checkpoint_number(n) is not None and os.path.isdir(os.path.join(folder, n)))
