"""Where saved files live: the run folder, the model folder and the exported SavedModel.

Run folder (``flow2stereo train --out DIR``, written by training/loop.py)::

    config.ini            the full resolved config
    train.lock            who trains here (training/run_lock.py)
    train_result.json     what the last train() did: steps, last checkpoint (training/loop.py)
    checkpoints/          tf.train.CheckpointManager: ckpt-<step>.{index,data-*}, "checkpoint"
                          (tf.train.Checkpoint(model=, optimizer=, step=))
    logs/                 TensorBoard event files
    metrics.jsonl         one JSON object per logged step

Model folder (:func:`write_model_folder`: ``save_model``, ``flow2stereo convert-tf1`` and the
``assets/`` of every exported SavedModel)::

    config.ini            the full typed config
    model.json            :func:`model_metadata`: format, architecture, package version
    model.weights.h5      Keras weights

Exported SavedModel folder: ``saved_model.pb``, ``variables/`` and ``assets/``, a model
folder (without the weights when exported with ``--no-keras-weights``) plus
``serving.json`` (signatures, preprocessing, precision: serving/saved_model.py).

Every file is written through :mod:`flow2stereo_tf.atomic` (whole or not at all).  What made a
result is recorded as a :func:`model_identity` (path, checkpoint, step, sha256 of the weights).

This module knows names and layouts only; building networks from what it finds is
networks/model_io.py's job.
"""
from __future__ import annotations

import glob
import hashlib
import json
import os
import re
import shutil
import tempfile
import warnings
from dataclasses import dataclass
from typing import Callable, List, Optional, Tuple

from flow2stereo_tf import __version__, hardware
from flow2stereo_tf.atomic import pid_alive, write_bytes, write_json, write_text  # noqa: F401  (the one writer)
from flow2stereo_tf.config import CONFIG_FILENAME, Config
from flow2stereo_tf.errors import CheckpointError

# ------------------------------------------------------------ names
CHECKPOINT_DIR = "checkpoints"
CHECKPOINT_NAME = "ckpt"  # CheckpointManager's prefix: ckpt-<step>
LOG_DIR = "logs"
METRICS_FILENAME = "metrics.jsonl"
LOCK_FILENAME = "train.lock"
COMPUTE_FILENAME = "compute.json"  # what precision / XLA "auto" resolved to, and why
WEIGHTS_FILENAME = "model.weights.h5"
META_FILENAME = "model.json"
MODEL_FOLDER_FORMAT = "flow2stereo-tf model folder"
SAVED_MODEL_FILENAME = "saved_model.pb"
SAVED_MODEL_ASSETS = "assets"
SERVING_FILENAME = "serving.json"
PREDICT_MAKER_FILENAME = "predict.json"  # what made the frames of a predict --out folder
# TF writes a sharded checkpoint into <prefix>_temp/ and renames it when complete.
TEMP_SUFFIX = "_temp"
DAMAGED_SUFFIX = ".damaged"  # a damaged checkpoint's files, set aside (training/recovery.py)
RESULT_FILENAME = "train_result.json"  # what the last train() did (training/loop.py)
WORLD_FILENAME = "world.json"  # a synthetic world's parameters, written last (data/synthetic/dataset.py)
TARGETS_SUFFIX = ".zip"  # the teacher's targets of one sample (training/stage2/targets.py)
OLDER_TARGETS_SUFFIX = ".npz"  # their older format, refused until generate-targets --overwrite


def targets_path(targets_dir: str, sample_name: str) -> str:
    """``<targets_dir>/<sample_name>.zip``: the teacher's targets of one sample."""
    return os.path.join(targets_dir, sample_name + TARGETS_SUFFIX)


def worker_temp_dir(task_type: str, task_id: int, pid: Optional[int] = None) -> str:
    """``<tmp>/flow2stereo_<type>_<id>_<pid>``: where a non-chief worker saves its share of a
    collective checkpoint (process ``pid``, default this one)."""
    pid = os.getpid() if pid is None else pid
    return os.path.join(tempfile.gettempdir(), f"flow2stereo_{task_type}_{task_id}_{pid}")

__all__ = ["CHECKPOINT_DIR", "CHECKPOINT_NAME", "LOG_DIR", "METRICS_FILENAME", "LOCK_FILENAME",
           "WEIGHTS_FILENAME", "META_FILENAME", "MODEL_FOLDER_FORMAT", "SAVED_MODEL_FILENAME",
           "SAVED_MODEL_ASSETS", "SERVING_FILENAME", "CONFIG_FILENAME", "DAMAGED_SUFFIX",
           "RESULT_FILENAME", "WORLD_FILENAME", "TARGETS_SUFFIX", "OLDER_TARGETS_SUFFIX", "targets_path", "worker_temp_dir",
           "write_train_result",
           "checkpoint_number",
           "checkpoint_dir", "checkpoint_prefix", "checkpoint_prefixes", "checkpoint_damage",
           "newest_intact_checkpoint", "find_checkpoint_prefix", "DamagedCheckpointWarning",
           "temp_checkpoint_folders", "model_metadata", "write_model_folder", "read_model_metadata",
           "model_folder", "config_file_near", "config_near", "StoredModel", "locate_model", "model_identity",
           "describe_identity", "PREDICT_MAKER_FILENAME", "write_bytes", "write_json", "write_text",
           "pid_alive"]


# ------------------------------------------------------------ checkpoints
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


# ------------------------------------------------------------ model folders
def model_metadata(architecture: str) -> dict:
    """The content of every model.json: what a reader needs to build the network."""
    return {"format": MODEL_FOLDER_FORMAT, "architecture": architecture, "version": __version__}


def write_model_folder(folder: str, config: Config, architecture: str,
                       save_weights: Optional[Callable[[str], None]]) -> List[str]:
    """config.ini, model.json and (when ``save_weights`` is given: ``save_weights(path)``)
    model.weights.h5 into the existing ``folder``; returns the paths written."""
    config = config.override({"model.architecture": architecture})
    paths = [os.path.join(folder, CONFIG_FILENAME), os.path.join(folder, META_FILENAME)]
    config.to_ini(paths[0])
    write_json(paths[1], model_metadata(architecture))
    if save_weights is not None:
        paths.append(os.path.join(folder, WEIGHTS_FILENAME))
        save_weights(paths[-1])
    return paths


def replace_folder(out_dir: str, fill: Callable[[str], None], prefix: str) -> str:
    """Build ``out_dir`` in a temporary sibling (``fill(tmp)``), then swap it in: a crash
    leaves either the old folder or the new one, never half of one."""
    parent = os.path.dirname(os.path.abspath(out_dir))
    os.makedirs(parent, exist_ok=True)
    tmp = tempfile.mkdtemp(prefix=prefix, dir=parent)
    try:
        fill(tmp)
        if os.path.isdir(out_dir):
            shutil.rmtree(out_dir)
        os.replace(tmp, out_dir)
    finally:
        if os.path.isdir(tmp):
            shutil.rmtree(tmp, ignore_errors=True)
    return out_dir


def read_model_metadata(folder: str) -> Optional[dict]:
    """model.json of a model folder, or None when it has none."""
    path = os.path.join(folder, META_FILENAME)
    if not os.path.isfile(path):
        return None
    try:
        with open(path, encoding="utf-8") as f:
            meta = json.load(f)
    except (OSError, ValueError) as e:
        raise CheckpointError(f"cannot read {path}: {e}") from None
    if not isinstance(meta, dict):
        raise CheckpointError(f"{path} is not a JSON object")
    return meta


def model_folder(path: str) -> str:
    """``path`` itself, or for an exported SavedModel folder its ``assets/`` model folder.

    Raises:
      CheckpointError: a SavedModel that holds no Keras weights (exported with
        ``--no-keras-weights``, or not by flow2stereo).
    """
    if not (os.path.isdir(path) and os.path.isfile(os.path.join(path, SAVED_MODEL_FILENAME))) \
            or os.path.isfile(os.path.join(path, WEIGHTS_FILENAME)):
        return path
    assets = os.path.join(path, SAVED_MODEL_ASSETS)
    if os.path.isfile(os.path.join(assets, WEIGHTS_FILENAME)):
        return assets
    if os.path.isfile(os.path.join(assets, META_FILENAME)):
        raise CheckpointError(f"{path} is a SavedModel exported without Keras weights "
                              "(--no-keras-weights); re-export it without that flag, or load it "
                              "with tf.saved_model.load")
    raise CheckpointError(f"{path} is a SavedModel but not one exported by flow2stereo "
                          f"(no {SAVED_MODEL_ASSETS}/{WEIGHTS_FILENAME})")


def config_file_near(path: str) -> Optional[str]:
    """The config.ini in ``path``'s folder or its parent (a checkpoint prefix's run folder), or
    None: the one lookup of the config that belongs to a run, a model or a checkpoint."""
    here = path if os.path.isdir(path) else os.path.dirname(os.path.abspath(path))
    for folder in (here, os.path.dirname(here)):
        candidate = os.path.join(folder, CONFIG_FILENAME)
        if os.path.isfile(candidate):
            return candidate
    return None


def config_near(path: str) -> Config:
    """The config.ini near ``path`` (:func:`config_file_near`), else the defaults."""
    found = config_file_near(path)
    return Config.from_ini(found) if found else Config()


# ------------------------------------------------------------ the loader's view
@dataclass(frozen=True)
class StoredModel:
    """What :func:`locate_model` found at a path.

    ``weights``: a Keras weights file (model folder) or None; ``prefix``: a TF checkpoint
    prefix (ours or TF1) or None; ``config``: for weights, the config next to them with the
    architecture of model.json (for a prefix: None, read with ``config_near(prefix)`` once
    it is known not to be a TF1 checkpoint); ``where``: where a user fixes that architecture.
    """

    weights: Optional[str]
    prefix: Optional[str]
    config: Optional[Config]
    where: str


def locate_model(path: str) -> StoredModel:
    """The weights a path holds: a model folder, a run folder (its newest intact checkpoint),
    a CheckpointManager folder, a checkpoint prefix or an exported SavedModel folder.

    Raises:
      CheckpointError: nothing loadable at ``path``.
    """
    path = model_folder(path)
    if os.path.isdir(path) and os.path.isfile(os.path.join(path, WEIGHTS_FILENAME)):
        config, where = config_near(path), "[model] of its config.ini"
        meta = read_model_metadata(path)
        if meta is not None:
            config = config.override(
                {"model.architecture": meta.get("architecture", config.model.architecture)})
            where = f"its {META_FILENAME}"
        return StoredModel(os.path.join(path, WEIGHTS_FILENAME), None, config, where)
    if os.path.isdir(path):
        prefix = find_checkpoint_prefix(path)
        if prefix is None:
            raise CheckpointError(f"{path}: no {WEIGHTS_FILENAME} and no checkpoint found")
    elif os.path.isfile(path + ".index"):
        prefix = path
    else:
        raise CheckpointError(f"no model or checkpoint at {path}")
    return StoredModel(None, prefix, None, "[model] of the run's config.ini")


def _digest(paths: List[str]) -> str:
    digest = hashlib.sha256()
    for path in paths:
        digest.update(os.path.basename(path).encode("utf-8") + b"\0")
        with open(path, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                digest.update(block)
    return digest.hexdigest()


def model_identity(path: str) -> dict:
    """What names the weights at ``path`` (anything :func:`locate_model` reads): its own
    ``path``, the ``checkpoint`` file or prefix they come from, its ``step`` (None for a model
    folder) and the ``sha256`` of those files.  Outputs record it to say what made them; two
    identities name the same weights when their digests are equal, wherever the files lie.

    Raises:
      CheckpointError: nothing loadable at ``path``.
    """
    stored = locate_model(path)
    files = [stored.weights] if stored.weights else sorted(
        glob.glob(glob.escape(stored.prefix) + ".index") + glob.glob(glob.escape(stored.prefix) + ".data-*"))
    try:
        sha256 = _digest(files)
    except OSError as e:
        raise CheckpointError(f"cannot read {files[0] if files else path}: {e.strerror or e}") from None
    return {"path": os.path.abspath(path), "checkpoint": os.path.abspath(stored.weights or stored.prefix),
            "step": None if stored.weights else checkpoint_number(stored.prefix), "sha256": sha256}


def same_model(a: Optional[dict], b: Optional[dict]) -> bool:
    """Whether two :func:`model_identity` name the same weights (their digests; paths may differ)."""
    return bool(a and b and a.get("sha256") and a.get("sha256") == b.get("sha256"))


def describe_identity(identity: Optional[dict]) -> str:
    """``runs/a (ckpt-8, sha256 1a2b3c4d5e6f)``: a :func:`model_identity` in a few words."""
    if not identity:
        return "an unrecorded model"
    where = os.path.basename(identity.get("checkpoint") or "") or "?"
    return f"{identity.get('path')} ({where}, sha256 {str(identity.get('sha256'))[:12]})"


def write_compute_choice(run_folder: str, asked, resolved) -> str:
    """``RUN/compute.json``: the ``[train]`` precision / jit_compile asked for (``asked``, a
    TrainConfig), what ran (``resolved``) and why (``hardware.explain``), so a run folder says
    what ``auto`` became on its machine.  Written atomically; returns the path."""
    choice = {"precision": {"asked": asked.precision, "resolved": resolved.precision},
              "jit_compile": {"asked": str(asked.jit_compile).lower(),
                              "resolved": str(resolved.jit_compile).lower()},
              "machine": hardware.describe(), "why": hardware.explain("training")}
    return write_json(os.path.join(run_folder, COMPUTE_FILENAME), choice)


def write_train_result(path: str, result: dict) -> str:
    """``result`` (what one ``train()`` did: see training/loop.py) as JSON at ``path``,
    atomically; returns the path."""
    return write_json(path, result)
