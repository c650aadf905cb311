"""The names of what is saved: every file and folder of a run folder, a model folder and an
exported SavedModel (the layouts are drawn in the package's docstring), and the paths built
from nothing but names.  No TensorFlow, no file access."""
from __future__ import annotations

import os
import tempfile
from typing import Optional

__all__ = ["CHECKPOINT_DIR", "CHECKPOINT_NAME", "COMPUTE_FILENAME", "DAMAGED_SUFFIX",
           "LOCK_FILENAME", "LOG_DIR", "META_FILENAME", "METRICS_FILENAME", "MODEL_FOLDER_FORMAT",
           "OLDER_TARGETS_SUFFIX", "PREDICT_LOCK_FILENAME", "PREDICT_MAKER_FILENAME", "RESULT_FILENAME", "SUBMISSION_RECORD_FILENAME", "SAVED_MODEL_ASSETS",
           "SAVED_MODEL_FILENAME", "SERVING_FILENAME", "TARGETS_SUFFIX", "TEMP_SUFFIX",
           "WEIGHTS_FILENAME", "WORLD_FILENAME", "targets_path", "worker_temp_dir"]

CHECKPOINT_DIR = "checkpoints"
CHECKPOINT_NAME = "ckpt"  # CheckpointManager's prefix: ckpt-<step>
LOG_DIR = "logs"
METRICS_FILENAME = "metrics.jsonl"
LOCK_FILENAME = "train.lock"
COMPUTE_FILENAME = "compute.json"  # what ran: "auto" resolved, why, the config trained with
WEIGHTS_FILENAME = "model.weights.h5"
META_FILENAME = "model.json"
MODEL_FOLDER_FORMAT = "flow2stereo-tf model folder"
SAVED_MODEL_FILENAME = "saved_model.pb"
SAVED_MODEL_ASSETS = "assets"
SERVING_FILENAME = "serving.json"
PREDICT_MAKER_FILENAME = "predict.json"  # what made the frames of a predict --out folder
PREDICT_LOCK_FILENAME = "predict.lock"  # who writes into a predict --out folder (folder_lock)
SUBMISSION_RECORD_FILENAME = "submission.json"  # what made a submit --out folder (made_by.py)
# TF writes a sharded checkpoint into <prefix>_temp/ and renames it when complete.
TEMP_SUFFIX = "_temp"
DAMAGED_SUFFIX = ".damaged"  # a damaged checkpoint's files, set aside (training/recovery.py)
RESULT_FILENAME = "train_result.json"  # what the last train() did (training/loop.py)
WORLD_FILENAME = "world.json"  # a synthetic world's parameters, written last (data/synthetic/dataset.py)
TARGETS_SUFFIX = ".zip"  # the teacher's targets of one sample (training/stage2/targets.py)
OLDER_TARGETS_SUFFIX = ".npz"  # their older format, refused until generate-targets --overwrite


def targets_path(targets_dir: str, sample_name: str) -> str:
    """``<targets_dir>/<sample_name>.zip``: the teacher's targets of one sample."""
    return os.path.join(targets_dir, sample_name + TARGETS_SUFFIX)


def worker_temp_dir(task_type: str, task_id: int, pid: Optional[int] = None) -> str:
    """``<tmp>/flow2stereo_<type>_<id>_<pid>``: where a non-chief worker saves its share of a
    collective checkpoint (process ``pid``, default this one)."""
    pid = os.getpid() if pid is None else pid
    return os.path.join(tempfile.gettempdir(), f"flow2stereo_{task_type}_{task_id}_{pid}")
