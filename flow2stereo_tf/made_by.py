"""What made an output, as every writer of outputs records it, and what a rerun compares.

One rule for every record (teacher targets, KITTI submissions, exported SavedModels): an output
records everything that made it, in three fields::

    {"model":    storage.model_identity of the weights (path, checkpoint, step, sha256), or None,
     "settings": {name: value} of every setting that changes its numbers,
     "inputs":   [{"path": absolute path, "sha256": digest of its bytes}, ...] in their order}

and a rerun that would write it again compares all of it (:func:`differences`): the model by
its digest (a retrained model in the same folder is another model), the settings by value,
the inputs by content (a frame overwritten under the same name is another input; a folder
that moved is not).  No TensorFlow here.
"""
from __future__ import annotations

import hashlib
import os
from typing import Any, List, Mapping, Optional, Sequence

from flow2stereo_tf.storage.identity import describe_identity, same_model

__all__ = ["file_sha256", "made_by", "differences", "describe_differences", "refusal"]


def file_sha256(path: str) -> str:
    """The sha256 (hex) of the bytes of the file at ``path``."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def made_by(model: Optional[dict], settings: Mapping[str, Any], inputs: Sequence[str] = (),
            root: Optional[str] = None) -> dict:
    """The record of an output made by ``model`` (a ``storage.model_identity``, or None) with
    ``settings`` from the files ``inputs`` (their content digests are taken now).  ``root``: the
    inputs are a folder's frames, each also named by its path under ``root`` (then a rerun
    compares the frames by name, and frames added or gone since are no difference)."""
    return {"model": model, "settings": dict(settings),
            "inputs": [{"path": os.path.abspath(p), "sha256": file_sha256(p),
                        **({"name": os.path.relpath(p, root)} if root else {})} for p in inputs]}


def differences(old: Optional[dict], new: dict) -> List[str]:
    """How the output recorded by ``old`` differs from what ``new`` would make, in words, one
    item per difference (empty: the same); ``old`` None or without the three fields: ["no
    record of what made it"]."""
    if not isinstance(old, dict) or not {"model", "settings", "inputs"} <= set(old):
        return ["no record of what made it"]
    out = []
    if (old["model"] or new["model"]) and not same_model(old["model"], new["model"]):
        out.append(f"made by {describe_identity(old['model'])}, not {describe_identity(new['model'])}")
    for key, value in new["settings"].items():
        if key not in old["settings"]:
            out.append(f"{key} not recorded (now {value!r})")
        elif old["settings"][key] != value:
            out.append(f"{key} {old['settings'][key]!r} -> {value!r}")
    old_inputs, new_inputs = old["inputs"], new["inputs"]
    if all("name" in i for i in old_inputs + new_inputs):
        before = {i["name"]: i.get("sha256") for i in old_inputs}
        out += [f"input {i['path']} changed since" for i in new_inputs
                if i["name"] in before and before[i["name"]] != i["sha256"]]
    elif len(old_inputs) != len(new_inputs):
        out.append(f"made from {len(old_inputs)} inputs, now {len(new_inputs)}")
    else:
        out += [f"input {b['path']} changed since" for a, b in zip(old_inputs, new_inputs)
                if a.get("sha256") != b["sha256"]]
    return out


def describe_differences(items: List[str], shown: int = 3) -> str:
    """The first ``shown`` of :func:`differences` joined in one line."""
    more = f" (and {len(items) - shown} more)" if len(items) > shown else ""
    return "; ".join(items[:shown]) + more


def refusal(old: Optional[dict], new: dict, holds: str, remedy: str = "replace it") -> Optional[str]:
    """The one-line refusal of a writer that would replace an output made otherwise, or None
    when ``old`` (the existing output's record, None if it has none) records what ``new`` would
    make.  ``holds``: what is there, e.g. "OUT holds a SavedModel"; ``remedy``: what
    --overwrite does to it."""
    changed = differences(old, new)
    if not changed:
        return None
    return (f"{holds} made otherwise ({describe_differences(changed)}): "
            f"give --overwrite to {remedy}, or another --out")
