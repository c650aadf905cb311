"""training.optimizer.FusedAdam: TF1's Adam update (numpy reference), interchangeable
checkpoints with Keras's Adam, and the loss-scaled wrapper."""
import keras
import numpy as np
import pytest
import tensorflow as tf

from flow2stereo_tf.config import Config
from flow2stereo_tf.training.optimizer import FusedAdam, KerasInternalsWarning, make_optimizer


def adam_np(x, grads, lr, b1, b2, eps):
    """TF1 AdamOptimizer, written out."""
    m, v = np.zeros_like(x), np.zeros_like(x)
    for t, g in enumerate(grads, start=1):
        m = m + (g - m) * (1 - b1)
        v = v + (g * g - v) * (1 - b2)
        x = x - lr * np.sqrt(1 - b2 ** t) / (1 - b1 ** t) * m / (np.sqrt(v) + eps)
    return x


def _grads(rng, shapes, steps):
    return [[rng.normal(0, 1, s).astype(np.float32) for s in shapes] for _ in range(steps)]


def test_fused_adam_is_tf1_adam(rng):
    shapes = [(3, 3, 4, 5), (5,)]
    x0 = [rng.normal(0, 1, s).astype(np.float32) for s in shapes]
    grads = _grads(rng, shapes, 4)
    variables = [keras.Variable(x) for x in x0]
    opt = FusedAdam(learning_rate=0.05, beta_1=0.6, beta_2=0.8, epsilon=0.1)
    step = tf.function(lambda gs: opt.apply_gradients(zip(gs, variables)))
    for gs in grads:
        step([tf.constant(g) for g in gs])
    for k, x in enumerate(x0):
        want = adam_np(x.astype(np.float64), [gs[k].astype(np.float64) for gs in grads],
                       0.05, 0.6, 0.8, 0.1)
        np.testing.assert_allclose(variables[k].numpy(), want, rtol=1e-5, atol=1e-6)
    assert int(opt.iterations.numpy()) == 4
    # One fused kernel per variable, no Keras elementwise update.
    ops = [op.type for op in step.get_concrete_function(
        [tf.constant(g) for g in grads[0]]).graph.get_operations()]
    assert ops.count("ResourceApplyAdam") == len(shapes)
    assert "AssignSubVariableOp" not in ops


def test_a_keras_without_the_internals_gets_keras_adam_after_one_line(rng, monkeypatch):
    """When Keras's Adam no longer has what the fused update reads (simulated: one more name
    that this Keras lacks), build warns once, naming the Keras version, and the updates are
    Keras's own: still TF1's Adam, without the fused kernel."""
    monkeypatch.setattr(FusedAdam, "KERAS_INTERNALS",
                        FusedAdam.KERAS_INTERNALS + ("_renamed_by_a_later_keras",))
    shapes = [(4, 3), (3,)]
    x0 = [rng.normal(0, 1, s).astype(np.float32) for s in shapes]
    grads = _grads(rng, shapes, 3)
    variables = [keras.Variable(x) for x in x0]
    opt = FusedAdam(learning_rate=0.05, beta_1=0.6, beta_2=0.8, epsilon=0.1)
    with pytest.warns(KerasInternalsWarning) as caught:
        opt.build(variables)
    (message,) = [str(w.message) for w in caught]
    assert f"Keras {keras.__version__}" in message and "_renamed_by_a_later_keras" in message
    assert "\n" not in message
    step = tf.function(lambda gs: opt.apply_gradients(zip(gs, variables)))
    for gs in grads:
        step([tf.constant(g) for g in gs])
    for k, x in enumerate(x0):
        want = adam_np(x.astype(np.float64), [gs[k].astype(np.float64) for gs in grads],
                       0.05, 0.6, 0.8, 0.1)
        np.testing.assert_allclose(variables[k].numpy(), want, rtol=1e-5, atol=1e-6)
    ops = [op.type for op in step.get_concrete_function(
        [tf.constant(g) for g in grads[0]]).graph.get_operations()]
    assert "ResourceApplyAdam" not in ops


def test_checkpoints_move_between_keras_adam_and_fused_adam(rng, tmp_path, gap):
    """Same slots: a run saved with Keras's Adam resumes under FusedAdam (and the reverse)
    and continues as Keras's Adam would."""
    x0 = rng.normal(0, 1, (6, 4)).astype(np.float32)
    grads = [g[0] for g in _grads(rng, [(6, 4)], 5)]

    def run(optimizer_cls, var, first, last, restore_from=None, save_to=None):
        opt = optimizer_cls(learning_rate=0.01)
        opt.build([var])
        ckpt = tf.train.Checkpoint(var=var, opt=opt)
        if restore_from:
            ckpt.restore(restore_from).assert_existing_objects_matched()
        for g in grads[first:last]:
            opt.apply_gradients([(tf.constant(g), var)])
        return ckpt.save(str(save_to)) if save_to else var.numpy()

    want = run(keras.optimizers.Adam, keras.Variable(x0), 0, 5)
    saved = run(keras.optimizers.Adam, keras.Variable(x0), 0, 2, save_to=tmp_path / "k")
    got = run(FusedAdam, keras.Variable(x0), 2, 5, restore_from=saved)
    flips = "none (no threshold in Adam's update)"
    gap.allclose("weights, Keras Adam then FusedAdam", got, want, 1e-5, 1e-7, flips)
    saved = run(FusedAdam, keras.Variable(x0), 0, 3, save_to=tmp_path / "f")
    got = run(keras.optimizers.Adam, keras.Variable(x0), 3, 5, restore_from=saved)
    gap.allclose("weights, FusedAdam then Keras Adam", got, want, 1e-5, 1e-7, flips)
    assert np.abs(want - x0).max() > 1e-3  # five steps moved the weights


@pytest.mark.parametrize("precision", ["float32", "mixed_float16"])
def test_make_optimizer_updates_with_the_fused_kernel(precision, rng):
    cfg = Config().override({"train.learning_rate": 0.05, "train.beta1": 0.6, "train.beta2": 0.8,
                             "train.epsilon": 0.1}).train
    opt = make_optimizer(cfg, precision=precision)
    inner = getattr(opt, "inner_optimizer", opt)
    assert isinstance(inner, FusedAdam)
    x0 = rng.normal(0, 1, (7,)).astype(np.float32)
    grads = [g[0] for g in _grads(rng, [(7,)], 3)]
    var = keras.Variable(x0)
    for g in grads:
        inner.apply_gradients([(tf.constant(g), var)])
    np.testing.assert_allclose(var.numpy(), adam_np(x0.astype(np.float64), grads, 0.05, 0.6, 0.8, 0.1),
                               rtol=1e-5, atol=1e-6)
