"""The optimizer and the learning-rate schedule of both stages (``[train]`` section)."""
from __future__ import annotations

from typing import Optional

import keras
import tensorflow as tf


# ------------------------------------------------------------ Adam
class FusedAdam(keras.optimizers.Adam):
    """``keras.optimizers.Adam`` whose per-variable update is TF's one fused kernel.

    Keras writes the update as six elementwise ops and three assignments per variable; on
    a 2-core CPU that costs 39 ms per step for the network's 4.3 M weights against 14 ms
    for ``ResourceApplyAdam``, the kernel of TF1's ``AdamOptimizer``, which computes the
    same update:

        lr_t = lr sqrt(1 - beta2^t) / (1 - beta1^t)
        m <- m + (g - m)(1 - beta1);  v <- v + (g^2 - v)(1 - beta2)
        w <- w - lr_t m / (sqrt(v) + epsilon)

    Same slots (momentums, velocities) as Keras's Adam, so checkpoints of either restore
    into the other.  ``amsgrad`` falls back to Keras's update.
    """

    def update_step(self, gradient, variable, learning_rate):
        if self.amsgrad:
            return super().update_step(gradient, variable, learning_rate)
        index = self._get_variable_index(variable)
        dtype = variable.dtype
        step = tf.cast(self.iterations + 1, dtype)
        tf.raw_ops.ResourceApplyAdam(
            var=_handle(variable), m=_handle(self._momentums[index]),
            v=_handle(self._velocities[index]),
            beta1_power=tf.pow(tf.cast(self.beta_1, dtype), step),
            beta2_power=tf.pow(tf.cast(self.beta_2, dtype), step),
            lr=tf.cast(learning_rate, dtype), beta1=tf.cast(self.beta_1, dtype),
            beta2=tf.cast(self.beta_2, dtype), epsilon=tf.cast(self.epsilon, dtype),
            grad=tf.cast(gradient, dtype))


def _handle(variable):
    """The resource handle of a Keras or tf.Variable (a distributed one's local copy inside
    ``Strategy.extended.update``, where Keras calls ``update_step``)."""
    if isinstance(variable, keras.Variable):
        variable = variable.value
    return variable.handle


# ------------------------------------------------------------ schedule
def learning_rate_at(step: int, train_config) -> float:
    """Staircase decay: lr0 * decay_rate ** floor(step / decay_steps) (TF1 exponential_decay, staircase)."""
    return float(train_config.learning_rate
                 * train_config.decay_rate ** (int(step) // int(train_config.decay_steps)))


def learning_rate_tensor(step: tf.Tensor, train_config) -> tf.Tensor:
    k = tf.cast(step // int(train_config.decay_steps), tf.float32)
    return tf.constant(train_config.learning_rate, tf.float32) * tf.pow(
        tf.constant(train_config.decay_rate, tf.float32), k)


def make_optimizer(train_config, precision: Optional[str] = None) -> keras.optimizers.Optimizer:
    """Adam(lr, beta1, beta2, eps) as TF1's AdamOptimizer (its fused kernel,
    :class:`FusedAdam`); loss-scaled under mixed_float16.

    The learning rate starts at ``learning_rate``; the training loop assigns the
    staircase value for the current step before every update.
    """
    opt = FusedAdam(learning_rate=train_config.learning_rate,
                    beta_1=train_config.beta1, beta_2=train_config.beta2,
                    epsilon=train_config.epsilon)
    if (precision or train_config.precision) == "mixed_float16":
        # float16 gradients underflow without dynamic loss scaling.
        opt = keras.optimizers.LossScaleOptimizer(opt)
    return opt
