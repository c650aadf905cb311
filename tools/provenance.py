"""Where a record comes from: CPU, date, commit, command and package versions."""
from __future__ import annotations

import datetime
import os
import platform
import subprocess
import sys

from flow2stereo_tf import hardware

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _git(*args) -> str:
    try:
        return subprocess.run(["git", "-C", ROOT, *args], capture_output=True, text=True,
                              timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return ""


def provenance(argv) -> dict:
    """{"cpu", "date", "commit", "dirty", "command", "versions"} of this process."""
    import cv2
    import keras
    import numpy
    import tensorflow as tf
    return {"cpu": hardware.describe(),
            "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            "commit": _git("rev-parse", "HEAD"), "dirty": bool(_git("status", "--porcelain")),
            "command": "python " + " ".join(argv),
            "versions": {"python": platform.python_version(), "tensorflow": tf.__version__,
                         "keras": keras.__version__, "numpy": numpy.__version__,
                         "opencv": cv2.__version__, "platform": sys.platform}}
