"""What made the frames of a ``flow2stereo predict`` sequence folder: its ``predict.json``.

The folder records the model (``storage.model_identity``: path, checkpoint, step, sha256 of the
weights) and the settings that change the numbers (inference size, resizing, precision).  A
rerun into the folder keeps its complete frames only when both are the same; otherwise it is
refused with one line naming both makers, unless ``--overwrite`` asks to recompute: then the
record and the old frames are removed first, so a rerun killed half-way never mixes the frames
of two makers under one record.
"""
from __future__ import annotations

import json
import os
from typing import Iterable, Optional, Tuple

from flow2stereo_tf.atomic import write_json
from flow2stereo_tf.errors import DataError
from flow2stereo_tf.storage.identity import describe_identity, same_model
from flow2stereo_tf.storage.names import PREDICT_MAKER_FILENAME

FORMAT = "flow2stereo predict outputs 1"


def predict_maker(identity: dict, size: Optional[Tuple[int, int]], resize_method: str,
                  precision: str) -> dict:
    """The record of one predict run: ``identity`` (``storage.model_identity``), the inference
    ``size`` (None: each pair's own size rounded up to 64), ``resize_method`` and the resolved
    ``precision``."""
    return {"format": FORMAT, "model": identity, "size": list(size) if size else None,
            "resize_method": resize_method, "precision": precision}


def _same(old: dict, new: dict) -> bool:
    # The files' own path may move; the weights' digest and the settings make the numbers.
    return same_model(old.get("model"), new.get("model")) and all(
        old.get(k) == new.get(k) for k in ("size", "resize_method", "precision"))


def describe(maker: Optional[dict]) -> str:
    """``runs/a (ckpt-8, sha256 ...) at 64x192, bilinear, float32`` (or 'an unrecorded model')."""
    if not maker:
        return "an unrecorded model (no " + PREDICT_MAKER_FILENAME + ")"
    size = "x".join(map(str, maker["size"])) if maker.get("size") else "each pair's size rounded up to 64"
    return (f"{describe_identity(maker.get('model'))} at {size}, {maker.get('resize_method')}, "
            f"{maker.get('precision')}")


def read_maker(folder: str) -> Optional[dict]:
    """The record of ``folder``, or None (none, or one that does not read)."""
    try:
        with open(os.path.join(folder, PREDICT_MAKER_FILENAME), encoding="utf-8") as f:
            record = json.load(f)
    except (OSError, ValueError):
        return None
    return record if isinstance(record, dict) and record.get("format") == FORMAT else None


def check_folder(folder: str, outputs: Iterable[str], maker: dict, overwrite: bool) -> None:
    """DataError when ``folder`` holds some of ``outputs`` that another maker made (or that no
    record names) and ``overwrite`` is off."""
    if overwrite or not any(os.path.exists(p) for p in outputs):
        return
    old = read_maker(folder)
    if old is None or not _same(old, maker):
        raise DataError(f"{folder} holds frames made by {describe(old)}, not by {describe(maker)}: "
                        "give --overwrite to recompute them, or another --out")


def claim_folder(folder: str, outputs: Iterable[str], maker: dict, overwrite: bool) -> None:
    """Record ``maker`` in ``folder`` before its first frame is written; with ``overwrite``
    the old record, then the old ``outputs``, are removed first."""
    if overwrite:
        for path in [os.path.join(folder, PREDICT_MAKER_FILENAME), *outputs]:
            if os.path.lexists(path):
                os.remove(path)
    write_json(os.path.join(folder, PREDICT_MAKER_FILENAME), maker)
