"""Cached runs: one JSON "done" file per finished piece of work, so a re-run skips it.

The done file is written (atomically) only after the work finished: an interrupted run has
none, and its re-run does the work again - training then continues from the run folder's last
checkpoint (``training.loop.train`` resumes), evaluation starts over.  A done file made from a
model (``maker``: ``storage.model_identity``) records it, and is reused only for the same weights.
"""
from __future__ import annotations

import os
from typing import Callable, Optional

from flow2stereo_tf.atomic import read_json, write_json
from flow2stereo_tf.errors import DataError
from flow2stereo_tf.storage.identity import describe_identity, same_model


def is_done(path: str) -> bool:
    return os.path.isfile(path)


def cached(path: str, compute: Callable[[], object], allow_nan: bool = True,
           maker: Optional[dict] = None):
    """The value stored at ``path``, or ``compute()``'s, then stored there.

    ``maker``: the model the value comes from (a ``storage.model_identity``), stored as the
    value's ``"maker"``; a stored value of another maker is a DataError naming both.
    """
    if is_done(path):
        value = read_json(path)
        if maker is not None and not same_model(value.get("maker"), maker):
            raise DataError(f"{path} was made from {describe_identity(value.get('maker'))}, not from "
                            f"{describe_identity(maker)}: move it away (or use another --out) to redo it")
        return value
    value = compute()
    if maker is not None:
        value = {**value, "maker": maker}
    write_json(path, value, allow_nan=allow_nan)
    return value
