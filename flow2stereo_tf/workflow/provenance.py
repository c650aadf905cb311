"""Where a record came from: the CPU, the date, the code's commit, the command and the versions.

Every record the experiments write carries :func:`provenance` under the key ``"provenance"``
(``records.write_record``), so a figure can be traced to the machine and code that made it.
"""
from __future__ import annotations

import datetime
import os
import platform
import shlex
import subprocess
import sys
from typing import Dict, Optional, Sequence

import cv2
import keras
import numpy
import tensorflow

from flow2stereo_tf import hardware

# The checkout that holds the package (its git state is the code's).
REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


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


def git_state(repo: str = REPO) -> Dict[str, object]:
    """``{"commit", "dirty"}`` of the checkout ``repo``; both None outside a git checkout.

    Dirty means a tracked file differs from the commit (untracked run outputs do not count).
    """
    commit = _git(repo, "rev-parse", "HEAD")
    if commit is None:
        return {"commit": None, "dirty": None}
    status = _git(repo, "status", "--porcelain", "--untracked-files=no")
    return {"commit": commit.strip(), "dirty": None if status is None else bool(status.strip())}


def command_line(argv: Optional[Sequence[str]] = None) -> str:
    """The command that is running, as a user would type it: ``python tools/x.py --flag v``,
    ``python -m flow2stereo_tf.cli demo`` or ``flow2stereo demo`` (the console script).

    ``argv`` defaults to ``sys.argv``; a script inside the checkout is named relative to it.
    """
    argv = list(sys.argv if argv is None else argv) or [""]
    head, args = argv[0], argv[1:]
    inside = os.path.isabs(head) and head.startswith(REPO + os.sep)
    if inside and os.path.basename(head) == "__main__.py":
        module = os.path.relpath(os.path.dirname(head), REPO).replace(os.sep, ".")
        return shlex.join(["python", "-m", module, *args])
    if os.path.basename(head) == "flow2stereo":
        return shlex.join(["flow2stereo", *args])
    return shlex.join(["python", os.path.relpath(head, REPO) if inside else head, *args])


def package_versions() -> Dict[str, str]:
    return {"python": platform.python_version(), "tensorflow": tensorflow.__version__,
            "keras": keras.__version__, "numpy": numpy.__version__, "opencv": cv2.__version__}


def provenance(argv: Optional[Sequence[str]] = None, repo: str = REPO) -> Dict[str, object]:
    """``{"cpu", "date", "commit", "dirty", "command", "versions"}`` of this process, now
    (the fields every docs/runs record carries; tests/test_records.py checks them)."""
    return {"cpu": cpu(), "date": utc_now(), **git_state(repo),
            "command": command_line(argv), "versions": package_versions()}
