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

import json
import os
import shutil
import tempfile
from typing import Optional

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
    return cls(correlation=config.model.correlation, normalize_images=config.model.normalize_images)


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


def _restore_tf2(prefix: str, config: Config):
    model = build_model(config)
    status = tf.train.Checkpoint(model=model).restore(prefix)
    try:
        status.expect_partial().assert_existing_objects_matched()
    except AssertionError as e:
        raise CheckpointError(f"checkpoint {prefix} does not fit a "
                              f"{config.model.architecture} model: {e}") from None
    return model


def find_checkpoint_prefix(path: str) -> Optional[str]:
    """Latest checkpoint prefix of a run folder or a CheckpointManager folder, if any."""
    for folder in (os.path.join(path, "checkpoints"), path):
        if os.path.isdir(folder):
            latest = tf.train.latest_checkpoint(folder)
            if latest:
                return latest
    return None


def load_model(path: str):
    """Load a model from any of our formats or a TF1 checkpoint.

    ``path`` may be a model folder (``model.weights.h5``), a training run folder
    (latest checkpoint in ``checkpoints/``), a CheckpointManager folder, a TF2
    checkpoint prefix, or a TF1 DDFlow/SelFlow checkpoint prefix.  The config
    next to the weights decides the architecture.

    Raises:
      CheckpointError: nothing loadable at ``path``, or the weights do not fit.
    """
    from flow2stereo_tf.networks.tf1_checkpoint import load_tf1_checkpoint

    if os.path.isdir(path) and os.path.isfile(os.path.join(path, WEIGHTS_FILENAME)):
        config = config_near(path)
        meta_path = os.path.join(path, META_FILENAME)
        if os.path.isfile(meta_path):
            with open(meta_path, encoding="utf-8") as f:
                arch = json.load(f).get("architecture", config.model.architecture)
            config = config.override({"model.architecture": arch})
        model = build_model(config)
        try:
            model.load_weights(os.path.join(path, WEIGHTS_FILENAME))
        except Exception as e:
            raise CheckpointError(f"cannot load weights from {path}: {e}") from None
        return model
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
