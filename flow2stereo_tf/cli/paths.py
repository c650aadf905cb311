"""Output paths the commands check before they do any work (and so before anything is written)."""
from __future__ import annotations

import os

from flow2stereo_tf.errors import DataError


def _nearest_existing(path: str) -> str:
    existing = os.path.abspath(path)
    while not os.path.exists(existing):
        existing = os.path.dirname(existing)
    return existing


def check_out_dir(out: str, flag: str = "--out") -> None:
    """``out`` is a folder, or a path that can become one: DataError naming it otherwise."""
    if os.path.exists(out) and not os.path.isdir(out):
        raise DataError(f"{flag} {out} is an existing file; give a folder for the outputs")
    existing = _nearest_existing(out)
    if not os.path.isdir(existing):
        raise DataError(f"{flag} {out}: {existing} is a file, so the folder cannot be created")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise DataError(f"{flag} {out}: no permission to write in {existing}")


def check_out_file(out: str, flag: str = "--out") -> None:
    """``out`` is a file that can be written (it may exist): DataError naming it otherwise."""
    if os.path.isdir(out):
        raise DataError(f"{flag} {out} is a folder; give the file to write")
    existing = _nearest_existing(os.path.dirname(os.path.abspath(out)))
    if not os.path.isdir(existing):
        raise DataError(f"{flag} {out}: {existing} is a file, so the folder cannot be created")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise DataError(f"{flag} {out}: no permission to write in {existing}")
