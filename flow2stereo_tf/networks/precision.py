"""The Keras mixed-precision policy a model is built under (``[train] precision``, ``load_model(precision=)``),
and the float32 flow path inside a mixed-precision network.

Under ``mixed_bfloat16`` / ``mixed_float16`` the heavy convolutions compute in 16 bits, but the
flow path stays float32, as RAFT keeps its coordinates and flow updates in float32 inside an
autocast network (docs/fidelity.md, "Mixed precision"):

* ``flow_convs``: each estimator's last conv (the level's flow) and the context network's last
  conv compute in float32 (float32 inputs, kernel and output);
* ``warp``: the features are sampled in float32 (coordinates, bilinear weights, the gathers);
* ``cost_volume``: the normalised features and their sum over channels are float32; the cost
  volume is cast to the compute dtype only where it enters the estimator;
* ``bias_gradients``: the bias gradient of every 16-bit conv is summed in float32 (TensorFlow's
  CPU ``BiasAddGrad`` sums in the tensor's own type: in bfloat16 it was 10 % off for 9,216
  values, and the biases' gradients of a random-weights network 50 % off, docs/fidelity.md).

Under float32 every piece is the same computation as without it (bit-identical).
"""
from __future__ import annotations

import contextlib
from typing import FrozenSet, Iterable, Iterator, Union

import keras


@contextlib.contextmanager
def precision_policy(precision: str) -> Iterator[None]:
    """Set the Keras dtype policy for the models built inside, then restore the old one.

    ``mixed_bfloat16``/``mixed_float16`` compute in 16 bit with float32 variables;
    the models return float32 flows and the losses run in float32.
    """
    previous = keras.mixed_precision.global_policy()
    keras.mixed_precision.set_global_policy(precision)
    try:
        yield
    finally:
        keras.mixed_precision.set_global_policy(previous)


FLOW_PATH_PIECES = ("flow_convs", "warp", "cost_volume", "bias_gradients")


def float32_pieces(setting: Union[bool, str, Iterable[str]] = True) -> FrozenSet[str]:
    """``True`` / "all": every piece of :data:`FLOW_PATH_PIECES` in float32; ``False`` / "none":
    none (every op in the compute dtype, the flows cast to float32 only between levels); or an
    iterable (or comma-separated string) of piece names."""
    if setting is True or setting == "all":
        return frozenset(FLOW_PATH_PIECES)
    if setting is False or setting in ("none", ""):
        return frozenset()
    names = setting.split(",") if isinstance(setting, str) else list(setting)
    unknown = sorted(set(names) - set(FLOW_PATH_PIECES))
    if unknown:
        raise ValueError(f"unknown float32 flow-path pieces {unknown}; choose from {FLOW_PATH_PIECES}")
    return frozenset(names)
