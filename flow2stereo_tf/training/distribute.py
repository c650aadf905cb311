"""Strategy, precision and worker-role helpers for the training loop.

Everything here takes values from the config (``[train] strategy``,
``precision``) as arguments; nothing reads global flags.

* ``default``: ``tf.distribute.get_strategy()`` - one device, no wrapping, but
  the same ``scope``/``run``/``reduce`` API, so the loop has one code path.
* ``mirrored``: ``tf.distribute.MirroredStrategy`` over every local GPU (or the
  logical CPU devices a test configured).
* ``multi_worker``: ``tf.distribute.MultiWorkerMirroredStrategy``; the cluster
  comes from the ``TF_CONFIG`` environment variable, as TensorFlow defines it.
"""
from __future__ import annotations

import json
import os

import tensorflow as tf

from flow2stereo_tf.errors import ConfigError


def make_strategy(name: str) -> tf.distribute.Strategy:
    """The tf.distribute strategy named by ``[train] strategy``."""
    if name == "default":
        return tf.distribute.get_strategy()
    if name == "mirrored":
        return tf.distribute.MirroredStrategy()
    if name == "multi_worker":
        if not os.environ.get("TF_CONFIG"):
            raise ConfigError(
                "[train] strategy = multi_worker needs the TF_CONFIG environment variable "
                "(cluster spec and this worker's task); see docs/training.md")
        return tf.distribute.MultiWorkerMirroredStrategy()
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
    replicas = strategy.num_replicas_in_sync
    if global_batch < replicas or global_batch % replicas:
        raise ConfigError(
            f"[train] batch_size = {global_batch} (the global batch) must be a multiple of the "
            f"{replicas} replicas of the '{type(strategy).__name__}' strategy")
    return global_batch // replicas
