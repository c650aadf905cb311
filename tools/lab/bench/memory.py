"""Peak memory of one training step: TF's allocator where it counts, else the process's
high-water mark in a fresh subprocess (``python -m tools.lab.bench.memory SPEC``,
or ``tools/bench.py --peak-child SPEC``)."""
from __future__ import annotations

import os
import resource
import subprocess
import sys
import threading

import tensorflow as tf

from flow2stereo_tf.config import parse_size
from tools.lab.bench.steps import (
    LOWMEM,
    stage1_setup,
    stage1_step,
    stage2_setup,
    stage2_step,
    training_optimizer,
)

# The checkout holding tools/ and the package, first on the subprocess's path so that
# `python -m tools.lab.bench.memory` runs this code from any working folder.
_PACKAGE_PARENT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.dirname(
    os.path.abspath(__file__)))))


def memory_device():
    return "GPU:0" if tf.config.list_physical_devices("GPU") else "CPU:0"


def tf_peak_mb(step):
    """Peak allocator memory (MB) of one ``step()`` above what was allocated before, from
    tf.config.experimental.get_memory_info; None where the device does not track it
    (TF's CPU allocator reports 0)."""
    device = memory_device()
    try:
        tf.config.experimental.reset_memory_stats(device)
    except Exception:
        pass
    try:
        before = tf.config.experimental.get_memory_info(device)["current"]
        step().numpy()
        peak = tf.config.experimental.get_memory_info(device)["peak"]
    except Exception:
        return None
    return (peak - before) / 2 ** 20 if peak > 0 else None



def run_peak_child(spec: str) -> "float | None":
    """PEAK_MB printed by :func:`peak_child` of ``spec`` in a fresh subprocess."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [_PACKAGE_PARENT, env.get("PYTHONPATH")]))
    cmd = [sys.executable, "-m", "tools.lab.bench.memory", spec]
    res = subprocess.run(cmd, capture_output=True, text=True, env=env)
    for line in reversed(res.stdout.splitlines()):
        if line.startswith("PEAK_MB "):
            return float(line.split()[1])
    print(f"  peak-memory subprocess failed ({res.returncode}): {res.stderr[-500:]}", file=sys.stderr)
    return None


class PeakChildren:
    """:func:`run_peak_child` of each spec, one at a time in a background thread, in order.

    A child's peak is its own high-water mark, so it can run while the bench makes its own
    untimed first calls (traces: one core each); :meth:`pause` waits for the running child
    and holds the next until :meth:`resume`, so no child shares the cores with timed rounds.
    """

    def __init__(self, specs):
        self._specs = list(specs)
        self._results, self._paused, self._running = {}, False, False
        self._cond = threading.Condition()
        threading.Thread(target=self._run, daemon=True).start()

    def _run(self):
        for spec in self._specs:
            with self._cond:
                while self._paused:
                    self._cond.wait()
                self._running = True
            result = None
            try:
                result = run_peak_child(spec)
            finally:  # recorded even if it raised, so result() never waits forever
                with self._cond:
                    self._results[spec], self._running = result, False
                    self._cond.notify_all()

    def pause(self):
        with self._cond:
            self._paused = True
            while self._running:
                self._cond.wait()

    def resume(self):
        with self._cond:
            self._paused = False
            self._cond.notify_all()

    def result(self, spec: str) -> "float | None":
        """The child's peak MB (None if it failed); waits for it (resumes the queue first)."""
        if spec not in self._specs:
            raise KeyError(spec)
        self.resume()
        with self._cond:
            while spec not in self._results:
                self._cond.wait()
            return self._results[spec]


def proc_status_kib(field: str) -> int:
    with open("/proc/self/status", encoding="ascii") as f:
        for line in f:
            if line.startswith(field + ":"):
                return int(line.split()[1])
    raise OSError(f"no {field} in /proc/self/status")


def steady_step_peak_mb(step) -> float:
    """Peak resident memory (MB) of the first run of ``step()`` above the memory before it.

    The graph is traced first (``get_concrete_function``: Python memory that is not the
    step's); the run's peak is the kernel's high-water mark VmHWM, reset just before it
    (``/proc/self/clear_refs`` = 5, Linux).  A later run would read lower: the allocator keeps
    the first run's freed memory resident and reuses it.  Where the reset is unavailable:
    ru_maxrss after the run minus VmRSS before it.
    """
    step.get_concrete_function()
    before = proc_status_kib("VmRSS")
    try:
        with open("/proc/self/clear_refs", "w", encoding="ascii") as f:
            f.write("5")
        step().numpy()
        after = proc_status_kib("VmHWM")
    except OSError:
        step().numpy()
        after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return (after - before) / 1024


def stage2_peak_child(micro: int, size) -> int:
    task, model, batch, _ = stage2_setup("", size)
    step = stage2_step(task, model, batch, micro, training_optimizer())
    print(f"PEAK_MB {steady_step_peak_mb(step):.1f}")
    return 0


def peak_child(spec: str) -> int:
    kind, _, size = spec.partition(":")
    if kind.startswith("stage2-"):
        return stage2_peak_child(int(kind.split("-")[1]), parse_size(size, "--peak-child"))
    lowmem = kind == "lowmem"
    model, images = stage1_setup("", parse_size(size, "--peak-child"),
                                  LOWMEM["recompute"] if lowmem else "none")
    step = stage1_step(model, images, kind != "separate", training_optimizer(),
                       loss_recompute=lowmem)
    print(f"PEAK_MB {steady_step_peak_mb(step):.1f}")
    return 0


PEAK_METHOD = {"tf": "tf.config.experimental.get_memory_info peak over the step, in process",
               "rss": "VmHWM of the step's first run (traced before) minus VmRSS before it (high-water "
                      "mark reset through /proc/self/clear_refs), fresh subprocess per row"}


if __name__ == "__main__":
    sys.exit(peak_child(sys.argv[1]))
