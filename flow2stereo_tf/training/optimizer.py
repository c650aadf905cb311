"""The optimizer and the learning-rate schedule of both stages (``[train]`` section)."""
from __future__ import annotations

from typing import Optional

import keras
import tensorflow as tf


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
    """Adam(lr, beta1, beta2, eps) as TF1's AdamOptimizer; loss-scaled under mixed_float16.

    The learning rate starts at ``learning_rate``; the training loop assigns the
    staircase value for the current step before every update.
    """
    opt = keras.optimizers.Adam(learning_rate=train_config.learning_rate,
                                beta_1=train_config.beta1, beta_2=train_config.beta2,
                                epsilon=train_config.epsilon)
    if (precision or train_config.precision) == "mixed_float16":
        # float16 gradients underflow without dynamic loss scaling.
        opt = keras.optimizers.LossScaleOptimizer(opt)
    return opt
