"""The Keras mixed-precision policy a model is built under (``[train] precision``, ``load_model(precision=)``)."""
from __future__ import annotations

import contextlib
from typing import Iterator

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
