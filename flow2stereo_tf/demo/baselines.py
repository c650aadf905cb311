"""The classical baselines of an experiment (zero flow, OpenCV DIS / SGBM), evaluated once."""
from __future__ import annotations

from typing import Dict, Optional, Sequence

from flow2stereo_tf.demo.cache import cached
from flow2stereo_tf.demo.logger import Log
from flow2stereo_tf.evaluation.baselines import baseline_results

ROW_NAMES = {"zero_flow": "Zero flow", "opencv": "OpenCV DIS / SGBM"}


def cached_baselines(path: str, samples: Sequence, eval_config, dataset: str = "synthetic",
                     num_disparities: int = 64, log: Optional[Log] = None) -> Dict[str, dict]:
    """``{"zero_flow", "opencv"}`` results on ``samples``, cached in ``path``."""
    def compute():
        if log:
            log("evaluating the zero-flow and OpenCV baselines")
        return baseline_results(samples, eval_config, dataset=dataset, progress=False,
                                num_disparities=num_disparities)
    return cached(path, compute)
