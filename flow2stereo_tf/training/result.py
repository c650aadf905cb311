"""What one ``train()`` did, as the caller gets it (:class:`TrainResult`) and as its result
file holds it (:func:`result_record`, written by training/loop.py to ``train_result.json`` or
``--result``), so that another process reads a file instead of parsing the log; and what
``auto`` precision / XLA became on the run's machine (:func:`write_compute_choice`)."""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import List, Optional

from flow2stereo_tf import hardware
from flow2stereo_tf.atomic import write_json
from flow2stereo_tf.config import Config
from flow2stereo_tf.storage.names import COMPUTE_FILENAME


@dataclass
class TrainResult:
    """What ``training.loop.train`` did: steps, the last checkpoint, the metrics it logged.

    ``resumed_from``: the checkpoint the run continued from (None: it started at step 0);
    ``worker``: this process's (task type, index); ``weights_sha256``: the digest of the final
    weights and optimizer state, only when ``train(weights_digest=True)``.
    """

    out_dir: str
    start_step: int
    final_step: int
    last_checkpoint: Optional[str]
    metrics: List[dict] = field(default_factory=list)
    steps_per_sec: float = float("nan")
    resumed_from: Optional[str] = None
    worker: tuple = ("chief", 0)
    weights_sha256: Optional[str] = None


def result_record(result: TrainResult) -> dict:
    """The result file's content: a small JSON object another process (a check, a script)
    reads instead of parsing the log."""
    record = {"start_step": result.start_step, "resumed_from": result.resumed_from,
              "final_step": result.final_step, "last_checkpoint": result.last_checkpoint,
              "worker": list(result.worker)}
    if result.weights_sha256 is not None:
        record["weights_sha256"] = result.weights_sha256
    return record


def write_compute_choice(run_folder: str, asked, resolved, trained: Optional[Config] = None) -> str:
    """``RUN/compute.json``: what ran.  The ``[train]`` precision / jit_compile asked for
    (``asked``, a TrainConfig), what ran (``resolved``) and why (``hardware.explain``), so a run
    folder says what ``auto`` became on its machine; and ``trained``, the resolved config its
    checkpoints are trained with (``config``: {section: {key: value}}), which a resume compares
    (training/resume.py) also when config.ini was edited since.  Written atomically; returns the path."""
    choice = {"precision": {"asked": asked.precision, "resolved": resolved.precision},
              "jit_compile": {"asked": str(asked.jit_compile).lower(),
                              "resolved": str(resolved.jit_compile).lower()},
              "machine": hardware.describe(), "why": hardware.explain("training")}
    if trained is not None:
        choice["config"] = trained.as_dict()
    return write_json(os.path.join(run_folder, COMPUTE_FILENAME), choice)
