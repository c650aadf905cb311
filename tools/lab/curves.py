"""Learning curves of finished runs: every saved checkpoint evaluated once, cached per run."""
from __future__ import annotations

import os
from typing import Callable, List, Optional

from flow2stereo_tf.atomic import read_json, write_json
from flow2stereo_tf.demo.logger import Log
from tools.lab.checkpoints import checkpoint_prefix, checkpoint_steps

CURVE_FILENAME = "curve.json"


def run_curve(run: str, evaluate: Callable[[str, str], dict], log: Optional[Log] = None) -> List[dict]:
    """``[{"step", "flow", "stereo"}]`` for every checkpoint of ``run``, ascending.

    ``evaluate(run, prefix)`` returns a result with "flow" and "stereo"; the points are cached
    in ``run/curve.json`` (rewritten atomically after each), so a re-run evaluates only the
    checkpoints that are new.
    """
    cache_path = os.path.join(run, CURVE_FILENAME)
    points = {p["step"]: p for p in read_json(cache_path, [])}
    for step in checkpoint_steps(run):
        if step in points:
            continue
        if log:
            log(f"{os.path.basename(run)}: step {step}")
        metrics = evaluate(run, checkpoint_prefix(run, step))
        points[step] = {"step": step, "flow": metrics["flow"], "stereo": metrics["stereo"]}
        write_json(cache_path, [points[s] for s in sorted(points)])
    return [points[s] for s in sorted(points)]
