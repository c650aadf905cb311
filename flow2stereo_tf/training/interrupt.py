"""Ctrl-C and SIGTERM during training: finish the step, save the steps done, stop.

A user who presses Ctrl-C after hours of training wants those hours kept, and one who
presses it again wants out now.  :class:`StopRequests` turns the first SIGINT / SIGTERM
into a request the loop reads after each step (training/loop.py saves a checkpoint and
raises :class:`~flow2stereo_tf.errors.TrainingInterrupted`); the first signal also gives
both signals their default action back, so a second one ends the process at once,
without saving (the previous checkpoint stays intact; an unfinished ``ckpt-<n>_temp/`` is
removed by the next run, training/recovery.py).
"""
from __future__ import annotations

import signal
import threading
from typing import Optional

SIGNALS = (signal.SIGINT, signal.SIGTERM)


class StopRequests:
    """``with StopRequests() as stop: ... if stop.signal_number: ...``

    Handlers are installed only in the main thread (Python allows no other) and not over a
    signal the process ignores (``nohup``, a background job); the previous handlers come
    back on exit.
    """

    def __init__(self):
        self.signal_number: Optional[int] = None
        self._previous = {}

    @property
    def name(self) -> str:
        return signal.Signals(self.signal_number).name if self.signal_number else ""

    def _handle(self, signum, frame) -> None:
        self.signal_number = signum
        for sig in self._previous:
            signal.signal(sig, signal.SIG_DFL)  # the next one stops the process at once

    def __enter__(self) -> "StopRequests":
        if threading.current_thread() is threading.main_thread():
            for sig in SIGNALS:
                previous = signal.getsignal(sig)
                if previous is not signal.SIG_IGN:
                    self._previous[sig] = previous
                    signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc) -> None:
        for sig, previous in self._previous.items():
            signal.signal(sig, previous if previous is not None else signal.SIG_DFL)
        self._previous = {}
