"""What a training run writes as it goes: TensorBoard scalars and images, and ``metrics.jsonl``."""
from __future__ import annotations

import json
import math
import os
from typing import Optional

import numpy as np
import tensorflow as tf

from flow2stereo_tf.atomic import why_not_written, write_text
from flow2stereo_tf.errors import OutputError
from flow2stereo_tf.training.tasks.base import TrainTask

LOG_DIR = "logs"
METRICS_FILENAME = "metrics.jsonl"


# ------------------------------------------------------------ logging
def _summary_metadata(plugin: str):
    from tensorflow.core.framework import summary_pb2
    meta = summary_pb2.SummaryMetadata()
    meta.plugin_data.plugin_name = plugin
    return meta


def write_scalar(name: str, value: float, step: int) -> None:
    # tf.summary.scalar needs the tensorboard package; tf.summary.write does not.
    tf.summary.write(name, tf.constant(value, tf.float32), step=step,
                     metadata=_summary_metadata("scalars"))


def write_image(name: str, image: np.ndarray, step: int) -> None:
    # The TensorBoard images plugin format: [width, height, png bytes...] strings.
    png = tf.io.encode_png(tf.convert_to_tensor(image, tf.uint8))
    tensor = tf.stack([tf.as_string(image.shape[1]), tf.as_string(image.shape[0]), png])
    tf.summary.write(name, tensor, step=step, metadata=_summary_metadata("images"))


class MetricsFile:
    """metrics.jsonl: one line per logged step, flushed as written; trimmed on resume."""

    def __init__(self, path: Optional[str], resume_step: int):
        self.path = path
        self._f = None
        if path is None:
            return
        if os.path.isfile(path):
            self._trim(path, resume_step)
        self._f = open(path, "a", encoding="utf-8")

    @staticmethod
    def _trim(path: str, resume_step: int) -> None:
        # Lines after the restored checkpoint belong to the steps that will be redone.
        keep = []
        with open(path, encoding="utf-8") as f:
            for line in f:
                try:
                    if json.loads(line)["step"] <= resume_step:
                        keep.append(line if line.endswith("\n") else line + "\n")
                except (ValueError, KeyError, TypeError):
                    pass  # a line cut by a kill
        write_text(path, "".join(keep), "the metrics")

    def write(self, record: dict) -> None:
        if self._f is not None:
            # Strict JSON has no NaN/Infinity: a non-finite value is written as null.
            clean = {k: None if isinstance(v, float) and not math.isfinite(v) else v
                     for k, v in record.items()}
            try:
                self._f.write(json.dumps(clean, allow_nan=False) + "\n")
                self._f.flush()
            except OSError as e:  # a full disk: one line, not a traceback
                raise OutputError(f"cannot write {self.path}: {why_not_written(e)}") from None

    def close(self) -> None:
        if self._f is not None:
            self._f.close()


def should_log(done: int, total: int, every: int) -> bool:
    # A function of the step only, so a resumed run logs the same steps.
    return done == 1 or done == total or (every > 0 and done % every == 0)


def log_record(done: int, lr: float, terms: dict, task: TrainTask, rate: float) -> dict:
    record = {"step": done, "lr": lr, "loss": terms["total"]}
    for k in list(task.loss_names) + sorted(set(terms) - set(task.loss_names) - {"total"}):
        if k in terms:
            record[k] = terms[k]
    record["steps_per_sec"] = rate if math.isfinite(rate) else None  # strict JSON has no NaN
    return record
