"""What names a model's weights: :func:`model_identity` (path, checkpoint, step, sha256), so
that an output records what made it, and two identities compare by their digests."""
from __future__ import annotations

import glob
import hashlib
import os
from typing import List, Optional

from flow2stereo_tf.errors import CheckpointError
from flow2stereo_tf.storage.checkpoints import checkpoint_number
from flow2stereo_tf.storage.models import locate_model

__all__ = ["describe_identity", "model_identity", "same_model"]


def _digest(paths: List[str]) -> str:
    digest = hashlib.sha256()
    for path in paths:
        digest.update(os.path.basename(path).encode("utf-8") + b"\0")
        with open(path, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                digest.update(block)
    return digest.hexdigest()


def model_identity(path: str) -> dict:
    """What names the weights at ``path`` (anything :func:`locate_model` reads): its own
    ``path``, the ``checkpoint`` file or prefix they come from, its ``step`` (None for a model
    folder) and the ``sha256`` of those files.  Outputs record it to say what made them; two
    identities name the same weights when their digests are equal, wherever the files lie.

    Raises:
      CheckpointError: nothing loadable at ``path``.
    """
    stored = locate_model(path)
    files = [stored.weights] if stored.weights else sorted(
        glob.glob(glob.escape(stored.prefix) + ".index") + glob.glob(glob.escape(stored.prefix) + ".data-*"))
    try:
        sha256 = _digest(files)
    except OSError as e:
        raise CheckpointError(f"cannot read {files[0] if files else path}: {e.strerror or e}") from None
    return {"path": os.path.abspath(path), "checkpoint": os.path.abspath(stored.weights or stored.prefix),
            "step": None if stored.weights else checkpoint_number(stored.prefix), "sha256": sha256}


def same_model(a: Optional[dict], b: Optional[dict]) -> bool:
    """Whether two :func:`model_identity` name the same weights (their digests; paths may differ)."""
    return bool(a and b and a.get("sha256") and a.get("sha256") == b.get("sha256"))


def describe_identity(identity: Optional[dict]) -> str:
    """``runs/a (ckpt-8, sha256 1a2b3c4d5e6f)``: a :func:`model_identity` in a few words."""
    if not identity:
        return "an unrecorded model"
    where = os.path.basename(identity.get("checkpoint") or "") or "?"
    return f"{identity.get('path')} ({where}, sha256 {str(identity.get('sha256'))[:12]})"
