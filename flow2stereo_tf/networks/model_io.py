"""Our own model format, and one loader for every kind of checkpoint a user has.

A *model folder* (written by :func:`save_model`, ``flow2stereo convert-tf1`` and
next to every SavedModel) holds::

    config.ini          the full typed config (flow2stereo_tf.config)
    model.json          {"architecture": "ddflow"|"selflow", "version": ...}
    model.weights.h5    Keras weights

A *training run folder* (written by ``flow2stereo train``) holds ``config.ini``
and ``checkpoints/`` (tf.train.CheckpointManager with ``model``, ``optimizer``
and ``step``).  :func:`load_model` reads both, a bare TF2 checkpoint prefix, and
the authors' TF1 checkpoints.
"""
from __future__ import annotations

import contextlib
import gc
import io
import json
import logging
import os
import re
import shutil
import tempfile
import warnings
from typing import Callable, Optional, Tuple

import tensorflow as tf

from flow2stereo_tf import __version__
from flow2stereo_tf.config import CONFIG_FILENAME, Config
from flow2stereo_tf.errors import CheckpointError


def init_weights(model, path: str) -> None:
    """Copy the weights of any checkpoint :func:`flow2stereo_tf.networks.model_io.load_model` reads.

    ``path``: one of our run folders, a model folder, a TF2 checkpoint prefix, or
    the authors' TF1 DDFlow/SelFlow prefix.  Only the model weights are copied:
    the optimizer and step start fresh, as TF1 reset its global step per stage.
    """

    source = load_model(path)
    if type(source) is not type(model):
        raise CheckpointError(f"init_checkpoint {path} holds a {type(source).__name__}, "
                              f"but [model] architecture builds a {type(model).__name__}")
    model.set_weights(source.get_weights())


WEIGHTS_FILENAME = "model.weights.h5"
META_FILENAME = "model.json"


def build_model(config: Optional[Config] = None):
    """A freshly initialised PWCFlow (``model.architecture = ddflow``) or SelFlowNet."""
    from flow2stereo_tf.networks.pwc_net import PWCFlow, SelFlowNet

    config = config or Config()
    cls = PWCFlow if config.model.architecture == "ddflow" else SelFlowNet
    return cls(correlation=config.model.correlation, normalize_images=config.model.normalize_images,
               recompute=config.model.recompute)


def architecture_of(model) -> str:
    from flow2stereo_tf.networks.pwc_net import SelFlowNet
    return "selflow" if isinstance(model, SelFlowNet) else "ddflow"


def save_model(model, config: Optional[Config], out_dir: str) -> str:
    """Write ``model`` with its config into ``out_dir`` (atomically replaced)."""
    config = (config or Config()).override({"model.architecture": architecture_of(model)})
    parent = os.path.dirname(os.path.abspath(out_dir))
    os.makedirs(parent, exist_ok=True)
    tmp = tempfile.mkdtemp(prefix=".tmp_model_", dir=parent)
    try:
        model.save_weights(os.path.join(tmp, WEIGHTS_FILENAME))
        config.to_ini(os.path.join(tmp, CONFIG_FILENAME))
        with open(os.path.join(tmp, META_FILENAME), "w", encoding="utf-8") as f:
            json.dump({"architecture": architecture_of(model), "version": __version__,
                       "format": "flow2stereo-tf model folder"}, f, indent=1)
        if os.path.isdir(out_dir):
            shutil.rmtree(out_dir)
        os.replace(tmp, out_dir)
    finally:
        if os.path.isdir(tmp):
            shutil.rmtree(tmp, ignore_errors=True)
    return out_dir


def config_near(path: str) -> Config:
    """The config.ini in ``path``'s folder or its parent (run dir), else the defaults."""
    here = path if os.path.isdir(path) else os.path.dirname(os.path.abspath(path))
    for folder in (here, os.path.dirname(here)):
        candidate = os.path.join(folder, CONFIG_FILENAME)
        if os.path.isfile(candidate):
            return Config.from_ini(candidate)
    return Config()


def _is_tf1_prefix(prefix: str) -> bool:
    try:
        names = tf.train.load_checkpoint(prefix).get_variable_to_shape_map()
    except Exception as e:
        raise CheckpointError(f"cannot read checkpoint {prefix}: {e}") from None
    return "feature_extractor/conv1_1/weights" in names


@contextlib.contextmanager
def _quiet_loading():
    """Silence what TF and Keras print while a checkpoint is tried against a model.

    A failed ``tf.train.Checkpoint.restore`` leaves a restore coordinator whose
    finaliser logs one warning per unmatched value: hundreds of lines for a run
    folder with Adam slots.  It is garbage-collected here, inside the silenced block.
    """
    logger = logging.getLogger("tensorflow")
    level = logger.level
    logger.setLevel(logging.ERROR)
    sink = io.StringIO()
    try:
        with warnings.catch_warnings(), contextlib.redirect_stdout(sink), \
                contextlib.redirect_stderr(sink):
            warnings.simplefilter("ignore")
            yield
            gc.collect()
    finally:
        logger.setLevel(level)


def _mismatch_summary(error: BaseException) -> str:
    """One line naming what does not fit, from TF's or Keras' (often huge) message."""
    text = str(error)
    m = re.search(r"incompatible tensor with shape (\(.*?\)) when attempting to restore variable "
                  r"with shape (\(.*?\)) and name ([^\s:]+)", text)
    if m:
        return (f"variable {m.group(3)} has shape {m.group(2)} in the model but {m.group(1)} "
                "in the checkpoint")
    m = re.search(r"Found (\d+) Python objects that were not bound", text)
    if m:
        names = re.findall(r"path=([^,\s>]+)", text) or re.findall(r"name=([^,\s>]+)", text)
        example = f" (e.g. {', '.join(names[:3])})" if names else ""
        return f"{m.group(1)} of the model's variables have no value in the checkpoint{example}"
    m = re.search(r"A total of (\d+) objects could not be loaded", text)
    if m:
        layer = re.search(r"Layer '([^']+)' (expected [^.]*)", text)
        example = f" (e.g. layer {layer.group(1)}: {layer.group(2)})" if layer else ""
        return f"{m.group(1)} layers of the model could not be loaded{example}"
    lines = [line.strip() for line in text.strip().splitlines() if line.strip()]
    first = lines[0] if lines else type(error).__name__
    return first if len(first) <= 200 else first[:200] + "..."


def _try_load(config: Config, load: Callable, unreadable: Callable[[Exception], bool], what: str):
    """(model, "") if ``load(model)`` fits ``config``'s architecture, else (None, what does not);
    CheckpointError when the file itself cannot be read (``unreadable(error)``)."""
    with _quiet_loading():
        model = build_model(config)
        try:
            load(model)
        except Exception as e:
            if unreadable(e):
                raise CheckpointError(f"cannot read {what}: {_mismatch_summary(e)}") from None
            return None, _mismatch_summary(e)
    return model, ""


def _restore_tf2_into(prefix: str):
    def load(model):
        status = tf.train.Checkpoint(model=model).restore(prefix)
        status.expect_partial().assert_existing_objects_matched()
    return load


def _try_restore_tf2(prefix: str, config: Config):
    """(model, "") if the TF2 checkpoint fits ``config``'s architecture, else (None, what does not)."""
    # A mismatch raises AssertionError / ValueError; anything else (tf.errors.OpError,
    # IndexError ...) is a missing or corrupt data file.
    return _try_load(config, _restore_tf2_into(prefix),
                     lambda e: not isinstance(e, (AssertionError, ValueError)),
                     f"checkpoint {prefix}")


def _try_load_weights(weights: str, config: Config):
    """(model, "") if the Keras weights file fits ``config``'s architecture, else (None, why)."""
    # h5py raises OSError for a file that is not HDF5 or is truncated; Keras raises ValueError,
    # KeyError ... for the weights of another model.
    return _try_load(config, lambda model: model.load_weights(weights),
                     lambda e: isinstance(e, OSError), f"weights file {weights}")


def _load_checked(attempt: Callable[[Config], Tuple[object, str]], what: str, config: Config,
                  where: str):
    """``attempt(config)``'s model, or a CheckpointError of a few lines naming the mismatch.

    When the weights fit the other architecture instead, the message says so.
    """
    model, problem = attempt(config)
    if model is not None:
        return model
    arch = config.model.architecture
    other = "selflow" if arch == "ddflow" else "ddflow"
    hint = ""
    if attempt(config.override({"model.architecture": other}))[0] is not None:
        hint = f"; its weights fit a {other} model: set architecture = {other} in {where}"
    raise CheckpointError(f"{what} a {arch} model: {problem}{hint}")


def _restore_tf2(prefix: str, config: Config):
    return _load_checked(lambda c: _try_restore_tf2(prefix, c),
                         f"checkpoint {prefix} does not fit", config,
                         "[model] of the run's config.ini")


class DamagedCheckpointWarning(UserWarning):
    """The newest checkpoint of a folder cannot be read back; an older intact one is used."""


def checkpoint_damage(prefix: str) -> Optional[str]:
    """None when every tensor of checkpoint ``prefix`` reads back, else why not (one line).

    TF checks each tensor's CRC as it reads it; a truncated ``.data-*`` file gives
    "IndexError: Read less bytes than requested", a flipped bit a DataLossError.
    """
    try:
        reader = tf.train.load_checkpoint(prefix)
        for name in reader.get_variable_to_shape_map():
            reader.get_tensor(name)
    except Exception as e:  # IndexError, tf.errors.OpError, ValueError: all mean unreadable
        lines = str(e).strip().splitlines()
        return f"{type(e).__name__}: {lines[0][:200] if lines else ''}".rstrip(": ")
    return None


def checkpoint_prefixes(folder: str) -> list:
    """The checkpoint prefixes (``<name>.index`` files) in a folder, newest first: by the
    ``-<step>`` number CheckpointManager gives them, then by time.  Unlike
    ``tf.train.latest_checkpoint`` this needs no intact ``checkpoint`` state file."""
    def order(prefix):
        m = re.search(r"-(\d+)$", prefix)
        return (int(m.group(1)) if m else -1, os.path.getmtime(prefix + ".index"))

    found = [os.path.join(folder, n[:-len(".index")]) for n in os.listdir(folder)
             if n.endswith(".index") and os.path.isfile(os.path.join(folder, n))]
    return sorted(found, key=order, reverse=True)


def newest_intact_checkpoint(folder: str) -> Tuple[Optional[str], list]:
    """(the newest intact prefix in ``folder`` or None, [(newer damaged prefix, why), ...])."""
    damaged = []
    for prefix in checkpoint_prefixes(folder):
        why = checkpoint_damage(prefix)
        if why is None:
            return prefix, damaged
        damaged.append((prefix, why))
    return None, damaged


def find_checkpoint_prefix(path: str) -> Optional[str]:
    """The newest intact checkpoint prefix of a run folder or a CheckpointManager folder, if any.

    A newer checkpoint that cannot be read back (a crash or a full disk during its write)
    is skipped with a :class:`DamagedCheckpointWarning`; CheckpointError if all are damaged.
    """
    for folder in (os.path.join(path, "checkpoints"), path):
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


SAVED_MODEL_FILENAME = "saved_model.pb"


def model_folder(path: str) -> str:
    """``path`` itself, or for an exported SavedModel folder its ``assets/`` model folder.

    Raises:
      CheckpointError: a SavedModel that holds no Keras weights (exported with
        ``--no-keras-weights``, or not by flow2stereo).
    """
    if not (os.path.isdir(path) and os.path.isfile(os.path.join(path, SAVED_MODEL_FILENAME))) \
            or os.path.isfile(os.path.join(path, WEIGHTS_FILENAME)):
        return path
    assets = os.path.join(path, "assets")
    if os.path.isfile(os.path.join(assets, WEIGHTS_FILENAME)):
        return assets
    if os.path.isfile(os.path.join(assets, META_FILENAME)):
        raise CheckpointError(f"{path} is a SavedModel exported without Keras weights "
                              "(--no-keras-weights); re-export it without that flag, or load it "
                              "with tf.saved_model.load")
    raise CheckpointError(f"{path} is a SavedModel but not one exported by flow2stereo "
                          f"(no assets/{WEIGHTS_FILENAME})")


def load_model(path: str, precision: str = "float32"):
    """Load a model from any of our formats or a TF1 checkpoint.

    ``precision``: the Keras policy the model computes in: ``float32`` (default, the
    reference numbers), ``mixed_bfloat16``, ``mixed_float16``, or ``auto`` = the fastest
    measured for inference on this machine (``hardware.resolve_precision``: bf16 on CPUs
    with AMX, float32 elsewhere).  Variables stay float32 and flows come back float32.

    ``path`` may be a model folder (``model.weights.h5``), a training run folder
    (latest checkpoint in ``checkpoints/``), a CheckpointManager folder, a TF2
    checkpoint prefix, a TF1 DDFlow/SelFlow checkpoint prefix, or an exported
    SavedModel folder (its ``assets/`` is a model folder).  The config next to
    the weights decides the architecture.

    Raises:
      CheckpointError: nothing loadable at ``path``, or the weights do not fit.
      ValueError: an unknown ``precision``.
    """
    from flow2stereo_tf.hardware import PRECISIONS, resolve_precision
    from flow2stereo_tf.networks.precision import precision_policy

    if precision != "auto" and precision not in PRECISIONS:
        raise ValueError(f"precision must be auto or one of {PRECISIONS}, got {precision!r}")
    with precision_policy(resolve_precision(precision, purpose="inference")):
        return _load_any(path)


def _load_any(path: str):
    from flow2stereo_tf.networks.tf1_checkpoint import load_tf1_checkpoint

    path = model_folder(path)
    if os.path.isdir(path) and os.path.isfile(os.path.join(path, WEIGHTS_FILENAME)):
        config = config_near(path)
        meta_path = os.path.join(path, META_FILENAME)
        where = "[model] of its config.ini"
        if os.path.isfile(meta_path):
            with open(meta_path, encoding="utf-8") as f:
                arch = json.load(f).get("architecture", config.model.architecture)
            config = config.override({"model.architecture": arch})
            where = f"its {META_FILENAME}"
        weights = os.path.join(path, WEIGHTS_FILENAME)
        return _load_checked(lambda c: _try_load_weights(weights, c),
                             f"the weights in {path} do not fit", config, where)
    if os.path.isdir(path):
        prefix = find_checkpoint_prefix(path)
        if prefix is None:
            raise CheckpointError(f"{path}: no {WEIGHTS_FILENAME} and no checkpoint found")
    elif os.path.isfile(path + ".index"):
        prefix = path
    else:
        raise CheckpointError(f"no model or checkpoint at {path}")
    if _is_tf1_prefix(prefix):
        return load_tf1_checkpoint(prefix)
    return _restore_tf2(prefix, config_near(prefix))
