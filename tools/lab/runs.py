"""What only the tools do with the demo's steps: train then evaluate in one call, the metrics part of
a result, the rows of a record gathered from its done files."""
from __future__ import annotations

import glob
from typing import Dict, List, Optional, Sequence

from flow2stereo_tf.atomic import read_json
from flow2stereo_tf.config import Config
from flow2stereo_tf.demo import Log, evaluate, train_run


def metrics(result: dict) -> Dict[str, dict]:
    """The ``{"flow", "stereo"}`` metrics of an evaluation result (a record row's part)."""
    return {"flow": result["flow"], "stereo": result["stereo"]}


def metrics_of(baselines: Dict[str, dict]) -> Dict[str, dict]:
    """The ``{"flow", "stereo"}`` part of each baseline, as records keep them."""
    return {k: metrics(baselines[k]) for k in ("zero_flow", "opencv")}


def train_and_evaluate(config: Config, run: str, samples: Sequence, label: str,
                       log: Optional[Log] = None, eval_config=None, dataset: str = "synthetic",
                       progress: bool = False) -> dict:
    """Train ``run`` with ``config``, then evaluate it (``eval_config``: default the run's)."""
    train_run(config, run, log=log, progress=progress)
    return evaluate(run, samples, config.eval if eval_config is None else eval_config,
                    label, dataset=dataset)


def gather(pattern: str) -> List[object]:
    """The values of every done file matching the glob ``pattern``, in path order: the rows of
    a record, this call's and earlier calls' (other settings) alike."""
    return [read_json(path) for path in sorted(glob.glob(pattern))]
