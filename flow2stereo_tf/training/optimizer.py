"""The optimizer and the learning-rate schedule of both stages (``[train]`` section)."""
from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Callable, Optional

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
    into the other.  ``amsgrad`` falls back to Keras's update, and so does a Keras whose Adam
    lacks the private attributes read here (:data:`KERAS_INTERNALS`, as in Keras 3.12-3.16):
    :meth:`build` then warns once, in one line naming the Keras version.
    """

    # What the fused update reads of Keras's Adam: its slot lists and their index.
    KERAS_INTERNALS = ("_get_variable_index", "_momentums", "_velocities")

    def build(self, var_list):
        super().build(var_list)
        missing = [name for name in self.KERAS_INTERNALS if not hasattr(self, name)]
        self._fused = not missing
        if missing:
            warnings.warn(f"FusedAdam: Keras {keras.__version__}'s Adam has no "
                          f"{', '.join(missing)}; using Keras's Adam update (the same update, "
                          "slower)", KerasInternalsWarning, stacklevel=2)

    def update_step(self, gradient, variable, learning_rate):
        if self.amsgrad or not self._fused:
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


class KerasInternalsWarning(UserWarning):
    """FusedAdam cannot read this Keras's Adam internals and uses Keras's own update."""


def _handle(variable):
    """The resource handle of a Keras or tf.Variable (a distributed one's local copy inside
    ``Strategy.extended.update``, where Keras calls ``update_step``)."""
    if isinstance(variable, keras.Variable):
        variable = variable.value
    return variable.handle


# ------------------------------------------------------------ schedule
@dataclass(frozen=True)
class StaircaseSchedule:
    """lr0 * decay_rate ** floor(step / decay_steps): TF1's exponential_decay with staircase.

    One object serves the optimizer (:meth:`tensor`, float32 inside the train step) and the
    logs (:meth:`at`, the exact value in double precision); both evaluate :meth:`_value`.
    """

    initial: float
    decay_rate: float
    decay_steps: int

    @classmethod
    def from_config(cls, train_config) -> "StaircaseSchedule":
        return cls(float(train_config.learning_rate), float(train_config.decay_rate),
                   int(train_config.decay_steps))

    def _value(self, step, number: Callable, power: Callable):
        return number(self.initial) * power(number(self.decay_rate), step // self.decay_steps)

    def at(self, step: int) -> float:
        """The learning rate of update ``step`` (0-based), as logged."""
        return float(self._value(int(step), float, pow))

    def tensor(self, step: tf.Tensor) -> tf.Tensor:
        """The same as a float32 tensor of an integer step tensor, as the optimizer applies it."""
        return self._value(step, lambda x: tf.constant(x, tf.float32),
                           lambda base, k: tf.pow(base, tf.cast(k, tf.float32)))


def learning_rate_at(step: int, train_config) -> float:
    return StaircaseSchedule.from_config(train_config).at(step)


def learning_rate_tensor(step: tf.Tensor, train_config) -> tf.Tensor:
    return StaircaseSchedule.from_config(train_config).tensor(step)


def make_optimizer(train_config, precision: Optional[str] = None) -> keras.optimizers.Optimizer:
    """Adam(lr, beta1, beta2, eps) as TF1's AdamOptimizer (its fused kernel,
    :class:`FusedAdam`); loss-scaled under mixed_float16.

    The learning rate starts at ``learning_rate``; the training loop assigns the
    :class:`StaircaseSchedule` value of the current step before every update.
    """
    opt = FusedAdam(learning_rate=train_config.learning_rate,
                    beta_1=train_config.beta1, beta_2=train_config.beta2,
                    epsilon=train_config.epsilon)
    if (precision or train_config.precision) == "mixed_float16":
        # float16 gradients underflow without dynamic loss scaling.
        opt = keras.optimizers.LossScaleOptimizer(opt)
    return opt
