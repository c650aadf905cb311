"""Gradient accumulation over micro-batches: one optimizer step, a fraction of the memory.

The paper's student trains with batch 4 at 320x896; the whole batch's 12-pair backward
does not fit a 24 GB machine, one example's does.  ``[train] micro_batch_size`` splits
each per-replica batch into passes whose gradients are summed before the update.
"""
from __future__ import annotations

from typing import Callable, Dict

import tensorflow as tf

from flow2stereo_tf.errors import ConfigError


def micro_batch_size(configured: int, replica_batch: int) -> int:
    """The examples per forward/backward pass: ``[train] micro_batch_size`` (0 = all)."""
    if not configured:
        return replica_batch
    if replica_batch % configured:
        raise ConfigError(f"[train] micro_batch_size = {configured} must divide the per-replica "
                          f"batch {replica_batch} (batch_size over the strategy's replicas)")
    return configured


def accumulate_micro_batches(loss_and_grads: Callable, batch: Dict[str, tf.Tensor],
                             replica_batch: int, micro_batch: int):
    """Sum of ``loss_and_grads`` (-> (terms, grads)) over consecutive micro-batches.

    The tasks' losses are per-example sums divided by the global batch, so the summed
    terms and gradients equal those of the whole batch up to rounding.  Each pass waits
    for the previous pass's gradients (a control dependency), so only one pass's
    activations are alive at a time: that, not the arithmetic, is what saves memory.
    """
    if micro_batch >= replica_batch:
        return loss_and_grads(batch)
    terms, grads = None, None
    for start in range(0, replica_batch, micro_batch):
        chunk = {k: v[start:start + micro_batch] for k, v in batch.items()}
        if grads is not None:
            with tf.control_dependencies([g for g in grads if g is not None]):
                chunk = {k: tf.identity(v) for k, v in chunk.items()}
        t, g = loss_and_grads(chunk)
        if grads is None:
            terms, grads = t, list(g)
            continue
        terms = {k: terms[k] + t[k] for k in terms}
        grads = [a if b is None else b if a is None else a + b for a, b in zip(grads, g)]
    return terms, grads
