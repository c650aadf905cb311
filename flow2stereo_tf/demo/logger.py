"""The one logger of the demo and the tools: ``[tag] message`` lines on stderr, flushed at once.

Progress goes to stderr so that a tool's stdout holds only its table or report.
"""
from __future__ import annotations

import sys
from typing import Callable

Log = Callable[[str], None]


def logger(tag: str) -> Log:
    """A ``log(message)`` function that prints ``[tag] message`` to stderr."""
    def log(message: str) -> None:
        print(f"[{tag}] {message}", file=sys.stderr, flush=True)
    return log
