"""Cached runs: one JSON "done" file per finished piece of work, so a re-run skips it.

The done file is written (atomically) only after the work finished: an interrupted run has
none, and its re-run does the work again - training then continues from the run folder's last
checkpoint (``training.loop.train`` resumes), evaluation starts over.
"""
from __future__ import annotations

import glob
import os
from typing import Callable, List

from flow2stereo_tf.workflow.records import read_json, write_json


def is_done(path: str) -> bool:
    return os.path.isfile(path)


def cached(path: str, compute: Callable[[], object], allow_nan: bool = True):
    """The value stored at ``path``, or ``compute()``'s, then stored there."""
    if is_done(path):
        return read_json(path)
    value = compute()
    write_json(path, value, allow_nan=allow_nan)
    return value


def gather(pattern: str) -> List[object]:
    """The values of every done file matching the glob ``pattern``, in path order: the rows of
    a record, this call's and earlier calls' (other settings) alike."""
    return [read_json(path) for path in sorted(glob.glob(pattern))]
