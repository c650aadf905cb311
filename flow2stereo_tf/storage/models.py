"""The model folder (config.ini, model.json, model.weights.h5): its metadata, its writer and
reader, the config that belongs to a run, a model or a checkpoint, and what a path holds for
the loader (:func:`locate_model`)."""
from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Callable, List, Optional

from flow2stereo_tf import __version__
from flow2stereo_tf.atomic import read_json, write_json
from flow2stereo_tf.config import CONFIG_FILENAME, Config
from flow2stereo_tf.errors import CheckpointError
from flow2stereo_tf.storage.checkpoints import find_checkpoint_prefix
from flow2stereo_tf.storage.names import (
    META_FILENAME,
    MODEL_FOLDER_FORMAT,
    SAVED_MODEL_ASSETS,
    SAVED_MODEL_FILENAME,
    WEIGHTS_FILENAME,
)

__all__ = ["StoredModel", "config_file_near", "config_near", "locate_model", "model_folder",
           "model_metadata", "read_model_metadata", "write_model_folder"]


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


def read_model_metadata(folder: str) -> Optional[dict]:
    """model.json of a model folder, or None when it has none."""
    path = os.path.join(folder, META_FILENAME)
    if not os.path.isfile(path):
        return None
    try:
        meta = read_json(path)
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
