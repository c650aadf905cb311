"""Where a record came from: the CPU, the date, the code's commit, the command and the versions.

Every record the demo and the tools write carries :func:`provenance` under the key ``"provenance"``
(``records.write_record``), so a figure can be traced to the machine and code that made it.
"""
from __future__ import annotations

import datetime
import importlib.metadata
import os
import platform
import shlex
import subprocess
import sys
from typing import Dict, Optional, Sequence

import cv2
import numpy

from flow2stereo_tf import hardware


def source_root() -> Optional[str]:
    """The source tree (a checkout, or a copy of one: setup.py beside the package) the package
    is imported from, or None for an installed copy, whose folder (site-packages) git is then
    never asked about."""
    parent = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    return parent if os.path.isfile(os.path.join(parent, "setup.py")) else None


# The source tree that holds the package (its git state is the code's); None when installed.
REPO = source_root()


def cpu() -> Dict[str, object]:
    """The CPU's model name, the feature flags that decide the kernels, and its core count."""
    return {"model": hardware.cpu_name(),
            "flags": [f for f in hardware.FLAGS_OF_INTEREST if f in hardware.cpu_flags()],
            "cores": os.cpu_count(), "description": hardware.describe()}


def utc_now() -> str:
    """The current time in UTC, ISO 8601 to the second (``2026-01-31T12:00:00+00:00``)."""
    return datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")


def _git(repo: str, *args: str) -> Optional[str]:
    try:
        res = subprocess.run(["git", "-C", repo, *args], capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.SubprocessError):
        return None
    return res.stdout if res.returncode == 0 else None


def git_state(repo: Optional[str] = REPO) -> Dict[str, object]:
    """``{"commit", "dirty"}`` of the checkout ``repo``; both None outside a git checkout
    (and for ``repo=None``: an installed package).

    Dirty means a tracked file differs from the commit (untracked run outputs do not count).
    """
    commit = None if repo is None else _git(repo, "rev-parse", "HEAD")
    if commit is None:
        return {"commit": None, "dirty": None}
    status = _git(repo, "status", "--porcelain", "--untracked-files=no")
    return {"commit": commit.strip(), "dirty": None if status is None else bool(status.strip())}


def command_line(argv: Optional[Sequence[str]] = None, repo: Optional[str] = REPO) -> str:
    """The command that is running, as a user would type it: ``python -m tools.x --flag v``,
    ``python -m flow2stereo_tf.cli demo`` or ``flow2stereo demo`` (the console script).

    ``argv`` defaults to ``sys.argv``; a module of a package inside the checkout ``repo`` (what
    ``python -m`` runs) is named by its dotted name, another script inside it by its path
    relative to it.
    """
    argv = list(sys.argv if argv is None else argv) or [""]
    head, args = argv[0], argv[1:]
    inside = repo is not None and os.path.isabs(head) and head.startswith(repo + os.sep)
    if inside and os.path.isfile(os.path.join(os.path.dirname(head), "__init__.py")):
        module = os.path.relpath(os.path.splitext(head)[0], repo).split(os.sep)
        module = module[:-1] if module[-1] == "__main__" else module
        return shlex.join(["python", "-m", ".".join(module), *args])
    if os.path.basename(head) == "flow2stereo":
        return shlex.join(["flow2stereo", *args])
    return shlex.join(["python", os.path.relpath(head, repo) if inside else head, *args])


def _version(module: str, *distributions: str) -> Optional[str]:
    """The version of ``module``: its ``__version__`` when this process imported it, else
    that of the first installed distribution named (TensorFlow and Keras: a record written
    without them, as the tables' are, does not load them to name them)."""
    if module in sys.modules:
        return sys.modules[module].__version__
    for name in distributions:
        try:
            return importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            continue
    return None


def package_versions() -> Dict[str, str]:
    return {"python": platform.python_version(),
            "tensorflow": _version("tensorflow", "tensorflow", "tensorflow-cpu"),
            "keras": _version("keras", "keras"), "numpy": numpy.__version__,
            "opencv": cv2.__version__}


def provenance(argv: Optional[Sequence[str]] = None, repo: Optional[str] = REPO) -> Dict[str, object]:
    """``{"cpu", "date", "commit", "dirty", "command", "versions"}`` of this process, now
    (the fields every docs/runs record carries; tests/test_records.py checks them).

    ``repo``: the checkout whose commit the record names (default: the one the package is
    imported from; None for an installed package, whose commit is then None).
    """
    return {"cpu": cpu(), "date": utc_now(), **git_state(repo),
            "command": command_line(argv, repo), "versions": package_versions()}
