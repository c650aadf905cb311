"""Strategy, precision and worker-role helpers for the training loop.

Everything here takes values from the config (``[train] strategy``,
``precision``) as arguments; nothing reads global flags.

* ``default``: ``tf.distribute.get_strategy()`` - one device, no wrapping, but
  the same ``scope``/``run``/``reduce`` API, so the loop has one code path.
* ``mirrored``: ``tf.distribute.MirroredStrategy`` over every local GPU (or the
  logical CPU devices a test configured).
* ``multi_worker``: ``tf.distribute.MultiWorkerMirroredStrategy``; the cluster
  comes from the ``TF_CONFIG`` environment variable, as TensorFlow defines it
  (:func:`tf_config` writes one).  Only the chief writes the run folder; the other
  workers restore from the chief's checkpoints and save their (collective) copies
  to a temporary folder (:func:`checkpoint_dirs`).  A collective that fails because
  a worker died or hung becomes :class:`WorkerLost` (:func:`lost_worker_message`).
"""
from __future__ import annotations

import hashlib
import json
import os
import re
from typing import Optional, Sequence

import numpy as np
import tensorflow as tf

from flow2stereo_tf.errors import ConfigError, Flow2StereoError
from flow2stereo_tf.storage.names import worker_temp_dir

# What a collective raises when a peer is gone: UNAVAILABLE (connection refused, or the
# strategy's health check aborting collectives), DEADLINE_EXCEEDED ([train]
# collective_timeout_s ran out), CANCELLED/ABORTED (collectives aborted under a running op).
LOST_WORKER_ERRORS = (tf.errors.UnavailableError, tf.errors.DeadlineExceededError,
                      tf.errors.CancelledError, tf.errors.AbortedError)


class WorkerLost(Flow2StereoError):
    """A worker of a multi-worker run stopped or stopped answering; the run is stopped."""


def make_strategy(name: str, collective_timeout_s: float = 0.0) -> tf.distribute.Strategy:
    """The tf.distribute strategy named by ``[train] strategy``.

    ``collective_timeout_s`` (``[train] collective_timeout_s``, multi_worker only): a
    collective (the gradient all-reduce) that has not completed after this
    many seconds fails, so a hung worker stops the others; 0 = no limit.
    """
    if not (collective_timeout_s >= 0 and np.isfinite(collective_timeout_s)):
        raise ConfigError(f"[train] collective_timeout_s = {collective_timeout_s!r}: use a "
                          f"number of seconds >= 0 (0 = no limit)")
    if name == "default":
        return tf.distribute.get_strategy()
    if name == "mirrored":
        return tf.distribute.MirroredStrategy()
    if name == "multi_worker":
        if not os.environ.get("TF_CONFIG"):
            raise ConfigError(
                "[train] strategy = multi_worker needs the TF_CONFIG environment variable "
                "(cluster spec and this worker's task); see docs/training.md")
        options = tf.distribute.experimental.CommunicationOptions(
            timeout_seconds=float(collective_timeout_s) if collective_timeout_s > 0 else None)
        return tf.distribute.MultiWorkerMirroredStrategy(communication_options=options)
    raise ConfigError(f"[train] strategy = {name!r}: use default, mirrored or multi_worker")


def worker_role(strategy: tf.distribute.Strategy) -> tuple:
    """(task_type, task_id) of this process; ("chief", 0) outside a cluster."""
    resolver = getattr(strategy, "cluster_resolver", None)
    if resolver is None or not getattr(resolver, "task_type", None):
        return "chief", 0
    return resolver.task_type, int(resolver.task_id or 0)


def is_chief(strategy: tf.distribute.Strategy) -> bool:
    """Whether this process writes the run folder (checkpoints, logs, metrics).

    In a multi-worker cluster the chief is task ``chief``/0, or ``worker``/0 when
    TF_CONFIG lists no chief (TensorFlow's convention).
    """
    task_type, task_id = worker_role(strategy)
    if task_type == "chief":
        return True
    if task_type == "worker" and task_id == 0:
        cluster = json.loads(os.environ.get("TF_CONFIG", "{}")).get("cluster", {})
        return "chief" not in cluster
    return False


def global_to_replica_batch(global_batch: int, strategy: tf.distribute.Strategy) -> int:
    """Per-replica batch; the config's batch_size is the global batch over all replicas."""
    return split_batch(global_batch, strategy.num_replicas_in_sync, type(strategy).__name__)


def split_batch(global_batch: int, replicas: int, strategy_name: str) -> int:
    """``global_batch`` examples per step over ``replicas``: the per-replica batch, or a one-line
    ConfigError saying how to run that batch (on fewer GPUs) or which batch this many GPUs need."""
    if global_batch >= replicas and global_batch % replicas == 0:
        return global_batch // replicas
    bigger = -(-global_batch // replicas) * replicas  # the next multiple of the replicas
    if global_batch == 1:
        how = "The paper's teacher batch is 1: train it on one GPU ([train] strategy = default)"
        recipe = "the paper's recipe"
    else:
        fits = [str(n) for n in range(1, global_batch + 1) if global_batch % n == 0]
        how = (f"Train batch {global_batch} on {', '.join(fits[:-1])} or {fits[-1]} GPUs "
               "(CUDA_VISIBLE_DEVICES picks them; [train] strategy = default for one)")
        recipe = "this config's recipe"
    raise ConfigError(
        f"[train] batch_size = {global_batch} (the global batch) cannot be split over the {replicas} "
        f"replicas of the {strategy_name}. {how}, or set [train] batch_size = {bigger} for "
        f"{replicas} GPUs (not {recipe}: {bigger / global_batch:g} times its batch; "
        "docs/training.md, several GPUs)")


def log_batch_split(global_batch: int, strategy: tf.distribute.Strategy, log) -> None:
    """Refuse a global batch the strategy cannot split, before anything is written; with more
    than one replica, say how it is split ("global batch 4 = 2 replicas x 2")."""
    per_replica = global_to_replica_batch(global_batch, strategy)
    replicas = strategy.num_replicas_in_sync
    if replicas > 1:
        log(f"global batch {global_batch} = {replicas} replicas x {per_replica} "
            f"({type(strategy).__name__}): losses are per example over the global batch, so a step "
            f"updates as batch {global_batch} on one device does (up to float rounding)")


def tf_config(workers: Sequence[str], index: int) -> str:
    """The ``TF_CONFIG`` value of worker ``index`` of a cluster of ``workers`` ("host:port").

    Worker 0 is the chief (there is no separate ``chief`` task).
    """
    workers = list(workers)
    if not workers or not 0 <= index < len(workers):
        raise ConfigError(f"worker index {index} is not in a cluster of {len(workers)} workers")
    return json.dumps({"cluster": {"worker": workers}, "task": {"type": "worker", "index": int(index)}})


def checkpoint_dirs(run_checkpoints: str, strategy: tf.distribute.Strategy) -> tuple:
    """(read_dir, write_dir) of this worker's checkpoints.

    Every worker resumes from the chief's checkpoints (``run_checkpoints``, the run folder's
    ``checkpoints/``; TensorFlow's convention is a folder all workers can read).  Saving is
    collective, so every worker saves; a non-chief writes to a temporary folder of its own
    (``storage.worker_temp_dir``/checkpoints, made by its first save) that the
    loop deletes at the end.
    """
    if is_chief(strategy):
        return run_checkpoints, run_checkpoints
    temp = worker_temp_dir(*worker_role(strategy))
    return run_checkpoints, os.path.join(temp, os.path.basename(run_checkpoints))


def lost_worker_message(error: Exception, collective_timeout_s: float,
                        last_checkpoint: Optional[str]) -> str:
    """The one line a worker prints when a collective failed because a peer is gone."""
    if isinstance(error, tf.errors.DeadlineExceededError):
        why = f"a collective did not complete within [train] collective_timeout_s = {collective_timeout_s:g} s"
    else:
        why = "a worker of the cluster is unreachable or stopped"
    detail = _cause(str(getattr(error, "message", error)))
    resume = (f"the last checkpoint {last_checkpoint} is where a restart resumes"
              if last_checkpoint else "no checkpoint had been written yet")
    return (f"multi-worker training stopped: {why} ({type(error).__name__}: {detail}); "
            f"{resume}: start every worker again with the same command")


def _cause(text: str) -> str:
    """TF's error text without the graph's Python stack, node names and gRPC details."""
    # e.g. "Graph execution error:\n\nDetected at node X defined at ...:\n  File ...\n
    # {{function_node ...}} Collective ops is aborted by: <cause>\n\t [[{{node X}}]]
    # Additional GRPC error information ..."
    lines = [ln for ln in text.split("Additional GRPC error")[0].splitlines()
             if ln.strip() and not ln[:1].isspace()
             and not ln.startswith(("Graph execution error", "Detected at node"))]
    return " ".join(re.sub(r"\{\{.*?\}\}", " ", " ".join(lines)).split())[:300]


def weights_digest(variables) -> str:
    """SHA-256 (hex) of the values of ``variables`` in order: equal on two workers (or two
    runs) exactly when every weight is bitwise equal."""
    sha = hashlib.sha256()
    for v in variables:
        value = np.ascontiguousarray(v.numpy())
        sha.update(f"{value.dtype}{value.shape}".encode())
        sha.update(value.tobytes())
    return sha.hexdigest()
