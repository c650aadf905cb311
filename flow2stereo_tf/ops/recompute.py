"""Recomputation in the backward pass: trade compute for the memory of kept activations."""
from __future__ import annotations

import tensorflow as tf


def checkpointed(fn, on: bool = True):
    """``fn``, or ``fn`` under ``tf.recompute_grad`` (same weights, same numbers): its inner
    activations are dropped after the forward pass and recomputed in the backward pass.

    Each output goes through a shape-preserving reshape, whose gradient turns an
    ``IndexedSlices`` (from a ``tf.gather`` of the output, as ``forward_all_pairs`` does
    with the pyramid) into the dense tensor that ``tf.recompute_grad`` requires."""
    if not on:
        return fn
    inner = tf.recompute_grad(fn)

    def run(*args):
        return tf.nest.map_structure(lambda t: tf.reshape(t, tf.shape(t)), inner(*args))
    return run
