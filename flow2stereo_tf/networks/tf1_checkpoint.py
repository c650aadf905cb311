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


def _open(prefix: str):
    if os.path.isdir(prefix):
        latest = tf.train.latest_checkpoint(prefix)
        if latest is None:
            raise CheckpointError(f"no TF1 checkpoint found in folder {prefix}")
        prefix = latest
    if not os.path.exists(prefix + ".index"):
        raise CheckpointError(f"TF1 checkpoint not found: {prefix}.index does not exist "
                              "(pass the prefix, e.g. models/KITTI/census_occlusion/model)")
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
      prefix: checkpoint prefix (``.../model`` for ``model.index`` +
        ``model.data-00000-of-00001``) or a folder with a ``checkpoint`` file.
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
