"""Train and evaluate: ``train(cfg, run)`` -> ``load_model(run)`` -> ``evaluate_model``.

The one place the demo and the tools train, build teacher targets and evaluate, so that they
all do it the same way.  ``train`` resumes a run folder from its last checkpoint.
"""
from __future__ import annotations

from typing import Dict, Optional, Sequence

from flow2stereo_tf.config import Config
from flow2stereo_tf.data.datasets import training_samples
from flow2stereo_tf.demo.logger import Log
from flow2stereo_tf.evaluation.loop import evaluate_model
from flow2stereo_tf.networks.model_io import load_model
from flow2stereo_tf.training.loop import train
from flow2stereo_tf.training.result import TrainResult

# The teacher's targets for stage 2 (the only import of that module in the demo).
from flow2stereo_tf.training.stage2.targets import generate_targets_from_checkpoint


def train_run(config: Config, run: str, log: Optional[Log] = None,
              progress: bool = False) -> TrainResult:
    """Train ``run`` to ``[train] steps`` (continuing from its last checkpoint)."""
    return train(config, run, progress=progress, log=log)


def evaluate(model, samples: Sequence, eval_config, label: str, dataset: str = "synthetic",
             progress: bool = False) -> dict:
    """``evaluate_model`` of a model (or anything ``load_model`` reads) on ``samples``."""
    if isinstance(model, str):
        model = load_model(model)
    return evaluate_model(model, samples, eval_config, dataset=dataset, label=label,
                          progress=progress)


def teacher_targets(teacher_dir, root: str, out_dir: str, splits=("training",),
                    log: Optional[Log] = None, progress: bool = False,
                    dataset: str = "synthetic", **options) -> Dict[str, int]:
    """The teacher's 12 flows and confidence maps for every training sample of ``root``'s
    ``splits`` (names, or one comma-separated string) in the layout of ``dataset`` (a name of
    ``data.datasets``), one file each under ``out_dir`` (resumable: complete files are skipped).

    ``teacher_dir`` is a run or model folder; ``options`` go to the targets' writer
    (``alpha1``, ``alpha2``: the confidence check's constants).
    """
    return generate_targets_from_checkpoint(teacher_dir, training_samples(dataset, root, splits),
                                            out_dir, progress=progress, log=log, **options)
