"""What made the files of a ``flow2stereo predict`` output folder: its ``predict.json``.

The folder records what made its files by the rule every output follows (flow2stereo_tf/made_by.py):
the model (``storage.model_identity``: path, checkpoint, step, sha256 of the weights), the
settings that change the numbers (inference size, resizing, precision; for one image pair also
whether it is a stereo pair) and the contents of the frames it reads (a frame overwritten since
is another input).  A rerun into the folder keeps its
complete files only when all of it is the same; otherwise it is refused with one line naming both
makers, unless ``--overwrite`` asks to recompute: then the record and the old files are removed
first, so a rerun killed half-way never mixes the files of two makers under one record.
"""
from __future__ import annotations

import json
import os
from typing import Iterable, Optional, Sequence, Tuple

from flow2stereo_tf.atomic import write_json
from flow2stereo_tf.errors import DataError
from flow2stereo_tf.made_by import describe_differences, differences, made_by
from flow2stereo_tf.storage.identity import describe_identity
from flow2stereo_tf.storage.names import PREDICT_MAKER_FILENAME

FORMAT = "flow2stereo predict outputs 2"
_FORMAT_1 = "flow2stereo predict outputs 1"  # model, size, resize_method, precision at the top level


def predict_maker(identity: dict, size: Optional[Tuple[int, int]], resize_method: str,
                  precision: str, stereo: Optional[bool] = None, inputs: Sequence[str] = (),
                  root: Optional[str] = None) -> dict:
    """The record of one predict output folder: ``identity`` (``storage.model_identity``), the
    inference ``size`` (None: each pair's own size rounded up to 64), ``resize_method``, the
    resolved ``precision``, for one image pair whether it is a ``stereo`` pair, and the
    ``inputs`` it is made from (their contents are digested now; ``root``: a sequence's folder,
    whose frames are then compared by name, see ``made_by``)."""
    settings = {"size": list(size) if size else None, "resize_method": resize_method, "precision": precision}
    if stereo is not None:
        settings["stereo"] = bool(stereo)
    return {"format": FORMAT, **made_by(identity, settings, inputs, root)}


def describe(maker: Optional[dict]) -> str:
    """``runs/a (ckpt-8, sha256 ...) at 64x192, bilinear, float32`` (or 'an unrecorded model')."""
    if not maker:
        return "an unrecorded model (no " + PREDICT_MAKER_FILENAME + ")"
    settings = maker.get("settings", {})
    size = "x".join(map(str, settings["size"])) if settings.get("size") else "each pair's size rounded up to 64"
    stereo = {True: ", a stereo pair", False: ", a flow pair"}.get(settings.get("stereo"), "")
    return (f"{describe_identity(maker.get('model'))} at {size}, {settings.get('resize_method')}, "
            f"{settings.get('precision')}{stereo}")


def read_maker(folder: str) -> Optional[dict]:
    """The record of ``folder`` (one of the first format read as this one), or None (none, or
    one that does not read)."""
    try:
        with open(os.path.join(folder, PREDICT_MAKER_FILENAME), encoding="utf-8") as f:
            record = json.load(f)
    except (OSError, ValueError):
        return None
    if not isinstance(record, dict):
        return None
    if record.get("format") == _FORMAT_1:
        return {"format": FORMAT, "model": record.get("model"), "inputs": [],
                "settings": {k: record.get(k) for k in ("size", "resize_method", "precision")}}
    return record if record.get("format") == FORMAT else None


def check_folder(folder: str, outputs: Iterable[str], maker: dict, overwrite: bool) -> None:
    """DataError when ``folder`` holds some of ``outputs`` that another maker made (or that no
    record names) and ``overwrite`` is off."""
    if overwrite or not any(os.path.exists(p) for p in outputs):
        return
    old = read_maker(folder)
    changed = differences(old, maker)
    if changed and all(c.startswith(("input ", "made from ")) for c in changed):
        raise DataError(f"{folder} holds frames made from other inputs ({describe_differences(changed)}): "
                        "give --overwrite to recompute them, or another --out")
    if changed:
        raise DataError(f"{folder} holds frames made by {describe(old)}, not by {describe(maker)}: "
                        "give --overwrite to recompute them, or another --out")


def claim_folder(folder: str, outputs: Iterable[str], maker: dict, overwrite: bool) -> None:
    """Record ``maker`` in ``folder`` before its first file is written; with ``overwrite``
    the old record, then the old ``outputs``, are removed first."""
    if overwrite:
        for path in [os.path.join(folder, PREDICT_MAKER_FILENAME), *outputs]:
            if os.path.lexists(path):
                os.remove(path)
    write_json(os.path.join(folder, PREDICT_MAKER_FILENAME), maker)
