"""The distributed train step: forward, loss, gradients (over micro-batches), Adam update.

The step sums each replica's per-example losses and divides by the GLOBAL batch, and the
strategy sums the replicas, so two replicas x batch 1 update like one replica x batch 2
(training/loop.py's module docstring lists what the loop guarantees).
"""
from __future__ import annotations

from typing import Callable, Dict

import keras
import tensorflow as tf

from flow2stereo_tf.training.distribute import global_to_replica_batch
from flow2stereo_tf.training.micro_batch import accumulate_micro_batches, micro_batch_size
from flow2stereo_tf.training.optimizer import StaircaseSchedule

# Dynamic loss scaling halves its scale at every skipped (non-finite) step, with no floor: a
# gradient that is NaN at every scale would skip every step while the scale sinks towards 0.
# Below 1 the scale no longer guards float16 gradients from underflow, and a gradient that still
# overflows there is not rounding: the step reports a divergence.
MIN_LOSS_SCALE = 1.0


class TrainStep:
    """Builds (once per task phase) and runs the distributed train step."""

    def __init__(self, task, model, optimizer, step_var, strategy, train_config,
                 schedule: StaircaseSchedule):
        self.task, self.model, self.optimizer = task, model, optimizer
        self.step_var, self.strategy, self.train_config = step_var, strategy, train_config
        self.schedule = schedule
        self.global_batch = int(train_config.batch_size)
        self.replica_batch = global_to_replica_batch(self.global_batch, strategy)
        self.micro_batch = micro_batch_size(train_config.micro_batch_size, self.replica_batch)
        self.loss_scaled = isinstance(optimizer, keras.optimizers.LossScaleOptimizer)
        self._fns: Dict[tuple, Callable] = {}

    def __call__(self, batch, phase: dict):
        key = tuple(sorted(phase.items()))
        if key not in self._fns:
            self._fns[key] = self._build(dict(phase))
        return self._fns[key](batch)

    def gradients_fn(self, phase: dict) -> Callable:
        """``batch -> (terms, gradients)`` of one replica's batch, summed over its micro-batches:
        the step without its update (the loss terms are already divided by the global batch)."""
        task, model, optimizer = self.task, self.model, self.optimizer
        variables = model.trainable_variables

        def loss_and_grads(batch):
            with tf.GradientTape() as tape:
                per_example = task.per_example_losses(model, batch, phase, self.micro_batch)
                # Sum over this replica's examples / GLOBAL batch: replicas then add up.
                terms = {k: tf.reduce_sum(v) / self.global_batch for k, v in per_example.items()}
                loss = terms["total"]
                if self.loss_scaled:
                    loss = optimizer.scale_loss(loss)
            return terms, tape.gradient(loss, variables)

        if self.train_config.jit_compile == "true":
            # XLA on the replica's forward/backward; the optimizer update stays outside.
            loss_and_grads = tf.function(loss_and_grads, jit_compile=True, autograph=False)
        return lambda batch: accumulate_micro_batches(loss_and_grads, batch, self.replica_batch,
                                                      self.micro_batch)

    def _build(self, phase: dict) -> Callable:
        optimizer, variables = self.optimizer, self.model.trainable_variables
        terms_and_gradients = self.gradients_fn(phase)

        def replica_step(batch):
            terms, grads = terms_and_gradients(batch)
            pairs = [(g, v) for g, v in zip(grads, variables) if g is not None]
            # With dynamic loss scaling an overflow is expected and skipped by the
            # optimizer; otherwise a non-finite gradient means divergence.
            grads_ok = tf.constant(True) if self.loss_scaled else tf.math.is_finite(
                tf.linalg.global_norm([g for g, _ in pairs]))
            ok = tf.logical_and(grads_ok, tf.math.is_finite(terms["total"]))
            optimizer.apply_gradients(pairs)
            if self.loss_scaled:  # read after the update: the scale of the step just taken
                ok = tf.logical_and(ok, optimizer.dynamic_scale >= MIN_LOSS_SCALE)
            return terms, tf.cast(tf.logical_not(ok), tf.int32)

        # autograph=False: the model and losses use Python control flow only on
        # static values, and converting every call costs seconds of tracing.
        @tf.function(autograph=False)
        def train_step(batch):
            lr = self.schedule.tensor(self.step_var)
            optimizer.learning_rate.assign(lr)
            terms, bad = self.strategy.run(replica_step, args=(batch,))
            reduce = lambda v: self.strategy.reduce(tf.distribute.ReduceOp.SUM, v, axis=None)
            terms = {k: reduce(v) for k, v in terms.items()}
            self.step_var.assign_add(1)
            return terms, lr, reduce(bad)

        return train_step
