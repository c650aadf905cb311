"""Import the authors' TF1 (TF-slim) DDFlow and SelFlow checkpoints.

The released checkpoints hold ``<scope>/<layer>/weights`` ([3,3,in,out], HWIO,
the same layout as a Keras Conv2D kernel: no transpose) and
``<scope>/<layer>/biases`` for 49 convs, plus the int32 global step
``Variable``; no optimizer slots.  They are read with
``tf.train.load_checkpoint`` (no TF1 needed).  The architecture is detected from
the input width of ``estimator_level_6/conv1``: 275 = DDFlow, 358 = SelFlow.
"""
from __future__ import annotations

import os
import re
from typing import Dict, List, Tuple

import numpy as np
import tensorflow as tf

from flow2stereo_tf.errors import CheckpointError
from flow2stereo_tf.networks.layers import LEVELS
from flow2stereo_tf.networks.pwc_net import PWCFlow, SelFlowNet

_DETECT_KEY = "estimator_level_6/conv1/weights"
_IN_CHANNELS = {275: "ddflow", 358: "selflow"}


def tf1_name_table(model) -> List[Tuple[str, "tf.Variable"]]:
    """``[(tf1 variable name, our variable)]`` for every weight of ``model``.

    Built by walking our layers, whose names follow the TF1 scopes.
    """
    table = []

    def add(scope, conv):
        table.append((f"{scope}/{conv.name}/weights", conv.kernel))
        table.append((f"{scope}/{conv.name}/biases", conv.bias))

    for conv in model.feature_extractor.convs:
        add("feature_extractor", conv)
    for level, estimator in zip(LEVELS, model.estimators):
        for conv in estimator.convs:
            add(f"estimator_level_{level}", conv)
    for conv in model.context_network.convs:
        add("context_network", conv)
    return table


# The authors' repository stores each checkpoint as two files beside its siblings
# (models/KITTI/census_occlusion.index + census_occlusion.data-00000-of-00001), so the
# prefix is models/KITTI/census_occlusion.
_EXAMPLE = "models/KITTI/census_occlusion for census_occlusion.index + .data-00000-of-00001"
_BUNDLE_SUFFIX = re.compile(r"\.(index|data-\d{5}-of-\d{5})$")


def _prefix_in_folder(folder: str) -> str:
    """The one checkpoint in ``folder``: its ``checkpoint`` file's, else its only ``*.index``."""
    latest = tf.train.latest_checkpoint(folder)
    if latest is not None:
        return latest
    found = sorted(name[:-len(".index")] for name in os.listdir(folder) if name.endswith(".index"))
    if len(found) == 1:
        return os.path.join(folder, found[0])
    if not found:
        raise CheckpointError(f"no TF1 checkpoint found in folder {folder} (no .index file)")
    raise CheckpointError(f"folder {folder} holds {len(found)} checkpoints ({', '.join(found)}): "
                          f"give one prefix, e.g. {os.path.join(folder, found[0])}")


def resolve_tf1_prefix(path: str) -> str:
    """The checkpoint prefix ``path`` means: a prefix as it is, a folder holding one checkpoint,
    or one of the bundle's files (``.index``, ``.data-00000-of-00001``) given by mistake."""
    if os.path.isdir(path):
        return _prefix_in_folder(path)
    stripped = _BUNDLE_SUFFIX.sub("", path)
    if stripped != path and os.path.exists(stripped + ".index"):
        return stripped
    if os.path.exists(path + ".index"):
        return path
    hint = f"pass the prefix, e.g. {_EXAMPLE}"
    parent = os.path.dirname(os.path.normpath(path))
    if parent and os.path.exists(parent + ".index"):  # README's old .../census_occlusion/model
        hint = f"did you mean {parent}? ({hint})"
    raise CheckpointError(f"TF1 checkpoint not found: {path}.index does not exist ({hint})")


def _open(prefix: str):
    prefix = resolve_tf1_prefix(prefix)
    try:
        return prefix, tf.train.load_checkpoint(prefix)
    except Exception as e:  # corrupt or truncated bundle
        raise CheckpointError(f"cannot read TF1 checkpoint {prefix}: {e}") from None


def detect_architecture(shapes: Dict[str, list], prefix: str = "") -> str:
    """Return "ddflow" or "selflow" from the checkpoint's variable shapes."""
    if _DETECT_KEY not in shapes:
        raise CheckpointError(
            f"{prefix}: not a DDFlow/SelFlow checkpoint (no variable {_DETECT_KEY!r})")
    in_ch = shapes[_DETECT_KEY][2]
    if in_ch not in _IN_CHANNELS:
        raise CheckpointError(
            f"{prefix}: {_DETECT_KEY} has {in_ch} input channels; expected 275 (DDFlow) "
            "or 358 (SelFlow)")
    return _IN_CHANNELS[in_ch]


def assign_tf1_weights(model, reader, prefix: str = "") -> None:
    """Copy every TF1 weight into ``model``; error naming any missing or mis-shaped one."""
    shapes = reader.get_variable_to_shape_map()
    table = tf1_name_table(model)
    missing = [name for name, _ in table if name not in shapes]
    if missing:
        raise CheckpointError(f"{prefix}: checkpoint lacks {len(missing)} variable(s), "
                              f"first: {missing[0]!r}")
    for name, var in table:
        if list(shapes[name]) != list(var.shape):
            raise CheckpointError(f"{prefix}: variable {name!r} has shape {shapes[name]}, "
                                  f"the model expects {list(var.shape)}")
    for name, var in table:
        var.assign(reader.get_tensor(name).astype(np.float32))
    used = {name for name, _ in table} | {"Variable", "global_step"}
    extra = sorted(k for k in shapes if k not in used and not k.startswith("_"))
    # Extra variables (e.g. optimizer slots of a custom checkpoint) are ignored, not fatal.
    model._tf1_unused_variables = extra


def load_tf1_checkpoint(prefix: str, correlation: str = "auto"):
    """Build the right model (PWCFlow or SelFlowNet) and load a TF1 checkpoint into it.

    Args:
      prefix: checkpoint prefix (``models/KITTI/census_occlusion`` for
        ``census_occlusion.index`` + ``census_occlusion.data-00000-of-00001``), a folder
        holding one checkpoint, or the bundle's ``.index`` / ``.data-...`` file.
      correlation: cost-volume implementation for the built model.

    Returns:
      A built :class:`~flow2stereo_tf.networks.pwc_net.PWCFlow` (DDFlow) or
      :class:`~flow2stereo_tf.networks.pwc_net.SelFlowNet` with the checkpoint's weights.

    Raises:
      CheckpointError: the file is missing or unreadable, or a variable is
        missing or has the wrong shape (the message names it).
    """
    prefix, reader = _open(prefix)
    arch = detect_architecture(reader.get_variable_to_shape_map(), prefix)
    model = PWCFlow(correlation=correlation) if arch == "ddflow" else SelFlowNet(correlation=correlation)
    assign_tf1_weights(model, reader, prefix)
    return model
