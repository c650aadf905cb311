"""Building networks, saving them, and one loader for every kind of checkpoint a user has.

The folders themselves (run folder, model folder, SavedModel assets: names, writers, the
newest intact checkpoint) belong to :mod:`flow2stereo_tf.storage`; this module builds the
network a folder describes and loads its weights.  :func:`load_model` reads model folders,
run folders, bare TF2 checkpoint prefixes, exported SavedModels and the authors' TF1
checkpoints.
"""
from __future__ import annotations

import contextlib
import gc
import io
import logging
import os
import re
import warnings
from typing import Callable, Optional, Tuple

import tensorflow as tf

from flow2stereo_tf.atomic import replace_folder
from flow2stereo_tf.config import Config
from flow2stereo_tf.errors import CheckpointError
from flow2stereo_tf.hardware import PRECISIONS, resolve_precision
from flow2stereo_tf.networks.precision import precision_policy
from flow2stereo_tf.networks.pwc_net import PWCFlow, SelFlowNet
from flow2stereo_tf.networks.tf1_checkpoint import load_tf1_checkpoint
from flow2stereo_tf.storage.models import config_near, locate_model, write_model_folder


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



def build_model(config: Optional[Config] = None):
    """A freshly initialised PWCFlow (``model.architecture = ddflow``) or SelFlowNet."""
    config = config or Config()
    cls = PWCFlow if config.model.architecture == "ddflow" else SelFlowNet
    return cls(correlation=config.model.correlation, normalize_images=config.model.normalize_images,
               recompute=config.model.recompute)


def architecture_of(model) -> str:
    return "selflow" if isinstance(model, SelFlowNet) else "ddflow"


def save_model(model, config: Optional[Config], out_dir: str) -> str:
    """Write ``model`` with its config into the model folder ``out_dir`` (atomically replaced)."""
    return replace_folder(out_dir, lambda tmp: write_model_folder(
        tmp, config or Config(), architecture_of(model), model.save_weights))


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


def load_model(path: str, precision: str = "float32"):
    """Load a model from any of our formats or a TF1 checkpoint.

    ``precision``: the Keras policy the model computes in: ``float32`` (default, the
    reference numbers), ``mixed_bfloat16``, ``mixed_float16``, or ``auto`` = the inference
    row of this kind of machine (``hardware.resolve_precision``: mixed_bfloat16 where bf16 is native, else float32).
    Variables stay float32 and flows come back float32.

    ``path`` may be a model folder (``model.weights.h5``), a training run folder
    (latest checkpoint in ``checkpoints/``), a CheckpointManager folder, a TF2
    checkpoint prefix, a TF1 DDFlow/SelFlow checkpoint prefix, or an exported
    SavedModel folder (its ``assets/`` is a model folder).  The config next to
    the weights decides the architecture.

    Raises:
      CheckpointError: nothing loadable at ``path``, or the weights do not fit.
      ValueError: an unknown ``precision``.
    """
    if precision != "auto" and precision not in PRECISIONS:
        raise ValueError(f"precision must be auto or one of {PRECISIONS}, got {precision!r}")
    with precision_policy(resolve_precision(precision, purpose="inference")):
        return _load_any(path)


def load_two_frame_model(path: str, command: str, precision: str = "float32") -> PWCFlow:
    """:func:`load_model` for the commands that run the 2-frame network on image pairs
    (``command``: predict, eval, generate-targets, submit).

    Raises:
      CheckpointError: ``path`` holds a SelFlow model: a 3-frame network (t-1, t, t+1) that
        this project only imports, and that no pair-based command can run.
    """
    model = load_model(path, precision=precision)
    if isinstance(model, SelFlowNet):
        raise CheckpointError(f"{path} holds a SelFlow model, a 3-frame network (frames t-1, t, t+1); "
                              f"{command} runs the 2-frame DDFlow/Flow2Stereo network on image pairs: "
                              "give a ddflow model (a flow2stereo train run, or convert-tf1 of a "
                              "DDFlow checkpoint)")
    return model


def _load_any(path: str):
    stored = locate_model(path)
    if stored.weights is not None:
        return _load_checked(lambda c: _try_load_weights(stored.weights, c),
                             f"the weights in {os.path.dirname(stored.weights)} do not fit",
                             stored.config, stored.where)
    if _is_tf1_prefix(stored.prefix):
        return load_tf1_checkpoint(stored.prefix)
    return _restore_tf2(stored.prefix, config_near(stored.prefix))
