"""``[model] recompute``: tf.recompute_grad around the network's blocks changes memory and
time only. The same weights give the same flows and the same gradients, the variables
(names, shapes) stay those of the plain model, and the backward pass really recomputes.

"estimators" gives bit-identical gradients. With "all", Grappler's arithmetic optimizer
regroups the sums in the warp's gradient across the recompute boundary: float32 rounding,
which the cancelling bias gradients of this census loss amplify to ~1e-5, as much as the
plain model's own eager-vs-tf.function difference. So the exact comparison of "all" runs
with that pass off (in both runs), and the default graph is held to the rounding level."""
import contextlib

import keras
import numpy as np
import pytest
import tensorflow as tf

import flow2stereo_tf as f2s
from flow2stereo_tf.config import Config
from flow2stereo_tf.errors import ConfigError
from flow2stereo_tf.losses.photometric import census_loss
from flow2stereo_tf.networks.all_pairs import forward_all_pairs
from flow2stereo_tf.networks.model_io import build_model
from flow2stereo_tf.networks.pwc_net import RECOMPUTE
from flow2stereo_tf.ops.warp import warp

PAIRS = ((1, 2), (1, 3))
# Convs the backward pass runs again: 5 x 6 estimator convs + 7 context convs; "all" adds
# the 12 pyramid convs.
EXTRA_CONVS = {"none": 0, "estimators": 37, "all": 49}


def _signature(model):
    return [(v.path, tuple(v.shape)) for v in model.variables], \
        [v.path for v in model.trainable_variables]


def _run(recompute, weights, images):
    """(flows, gradients, Conv2D ops in the traced step) of one census-loss step."""
    strategy = tf.distribute.get_strategy()  # the default strategy, as [train] strategy = default
    with strategy.scope():
        model = f2s.PWCFlow(recompute=recompute)
        model.set_weights(weights)

    @tf.function(autograph=False)
    def step():
        def replica():
            with tf.GradientTape() as tape:
                outs = forward_all_pairs(model, images, PAIRS)
                loss = tf.add_n([census_loss(images[i], warp(images[j], outs[(i, j)]["full_res"]))
                                 for i, j in PAIRS])
            return outs, tape.gradient(loss, model.trainable_variables)
        return strategy.run(replica)

    outs, grads = step()
    graph = step.get_concrete_function().graph
    convs = sum(op.type == "Conv2D" for op in graph.get_operations())
    return outs, grads, convs


@contextlib.contextmanager
def _arithmetic_optimization(on: bool):
    old = tf.config.optimizer.get_experimental_options().get("arithmetic_optimization", True)
    tf.config.optimizer.set_experimental_options({"arithmetic_optimization": on})
    try:
        yield
    finally:
        tf.config.optimizer.set_experimental_options({"arithmetic_optimization": old})


@pytest.fixture(scope="module")
def case(draw):
    rng = np.random.default_rng(7 + draw)
    images = {v: tf.constant(rng.random((2, 64, 128, 3), dtype=np.float32)) for v in (1, 2, 3, 4)}
    # Seeded: the weights (and so the rounding the tolerances are sized for) do not depend
    # on which tests ran before.
    keras.utils.set_random_seed(7 + draw)
    weights = f2s.PWCFlow().get_weights()
    return images, weights, _run("none", weights, images)


FLIPS = "the loss's warp border rule, where the flows differ by rounding (rare)"


def _assert_same(gap, outs, grads, ref_outs, ref_grads, rounding_only=False):
    """Flows allclose 1e-5; gradients allclose (rtol 1e-4, atol 1e-6), or, for
    ``rounding_only``, within 2 % in L2 per variable: twice the plain model's own
    eager-vs-tf.function difference (0.9 %) on this loss at random weights."""
    flows = max(float(np.max(np.abs(outs[p][k].numpy() - v.numpy()) / (1e-5 + 1e-7 * np.abs(v.numpy()))))
                for p in PAIRS for k, v in ref_outs[p].items())
    gap.check("flows (allclose rtol 1e-7, atol 1e-5)", flows, 1.0, FLIPS)
    assert len(grads) == len(ref_grads)
    worst = 0.0
    for variable, got, want in zip(f2s.PWCFlow().trainable_variables, grads, ref_grads):
        assert got is not None and float(tf.reduce_max(tf.abs(want))) > 0, variable.path
        got, want = got.numpy().astype(np.float64), want.numpy().astype(np.float64)
        if rounding_only:
            worst = max(worst, float(np.linalg.norm(got - want) / np.linalg.norm(want)))
        else:
            worst = max(worst, float(np.max(np.abs(got - want) / (1e-6 + 1e-4 * np.abs(want)))))
    if rounding_only:
        gap.check("gradients, relative L2 of the worst variable", worst, 2e-2, FLIPS)
    else:
        gap.check("gradients (allclose rtol 1e-4, atol 1e-6)", worst, 1.0, FLIPS)


def test_variables_are_those_of_the_plain_model():
    reference = _signature(f2s.PWCFlow())
    for recompute in RECOMPUTE:
        assert _signature(f2s.PWCFlow(recompute=recompute)) == reference
    assert _signature(f2s.SelFlowNet(recompute="all")) == _signature(f2s.SelFlowNet())
    model = build_model(Config().override({"model.recompute": "estimators"}))
    assert model.recompute == "estimators"
    assert f2s.PWCFlow.from_config(model.get_config()).recompute == "estimators"
    with pytest.raises(ConfigError):
        Config().override({"model.recompute": "everything"})
    with pytest.raises(ValueError):
        f2s.PWCFlow(recompute="everything")


def test_estimators_same_flows_and_gradients(case, gap):
    images, weights, (ref_outs, ref_grads, ref_convs) = case
    outs, grads, convs = _run("estimators", weights, images)
    _assert_same(gap, outs, grads, ref_outs, ref_grads)
    # The recomputation is in the graph: each wrapped conv runs a second time.
    assert convs - ref_convs == EXTRA_CONVS["estimators"]


@pytest.mark.slow  # a long training / benchmark / conversion: CI's slow step
def test_all_same_flows_and_gradients(case, gap):
    images, weights, (ref_outs, ref_grads, ref_convs) = case
    with _arithmetic_optimization(False):
        exact_ref = _run("none", weights, images)
        outs, grads, convs = _run("all", weights, images)
    _assert_same(gap, outs, grads, exact_ref[0], exact_ref[1])
    assert convs - exact_ref[2] == EXTRA_CONVS["all"]
    # The default graph: equal up to float32 regrouping (the plain model's eager run is as far).
    outs, grads, _ = _run("all", weights, images)
    _assert_same(gap, outs, grads, ref_outs, ref_grads, rounding_only=True)


@pytest.mark.parametrize("kind", ["census", "abs_robust"])
def test_recomputed_photometric_loss_has_the_same_value_and_gradients(kind, draw, gap):
    """``[loss] recompute``: the groups under tf.recompute_grad give L_p and dL_p/dw of the plain
    loss (reference: the same pairs without recomputation), masked and unmasked."""
    from flow2stereo_tf.losses.photometric import photometric_loss
    from flow2stereo_tf.views import PAIRS
    rng = np.random.default_rng(3 + draw)
    images = {v: tf.constant(rng.random((2, 24, 40, 3), dtype=np.float32)) for v in (1, 2, 3, 4)}
    flows = {p: tf.Variable(rng.normal(0, 2, (2, 24, 40, 2)).astype(np.float32)) for p in PAIRS}
    masks = {p: tf.constant((rng.random((2, 24, 40, 1)) > 0.3).astype(np.float32)) for p in PAIRS}
    for m in (masks, None):
        results = []
        for recompute in (False, True):
            with tf.GradientTape() as tape:
                loss = photometric_loss(images, flows, m, kind, recompute=recompute)
            grads = tape.gradient(loss, list(flows.values()))
            results.append((float(loss), np.concatenate([g.numpy().ravel() for g in grads])))
        (plain, g_plain), (recomputed, g_rec) = results
        flips = "none (the same flows and masks in both)"
        gap.check("loss, relative", abs(plain - recomputed) / abs(plain), 1e-6, flips)
        assert np.abs(g_plain).max() > 0
        gap.allclose("flow gradients", g_rec, g_plain, 1e-5, 1e-7, flips)


@pytest.mark.parametrize("stage", [1, 2])
def test_both_stages_objectives_honour_loss_recompute(stage, monkeypatch, draw, gap):
    """``[loss] recompute = photometric`` sends L_p of either stage's objective through the
    recomputed groups (one per reference view), ``none`` does not, and the value is the same."""
    from flow2stereo_tf.losses import photometric
    from flow2stereo_tf.losses.teacher import teacher_loss
    from flow2stereo_tf.training.stage2.loss import student_loss
    from flow2stereo_tf.views import PAIRS
    calls = []
    real = photometric._recomputed_terms

    def spy(views, flows, *args):
        calls.append(sorted({i for i, _ in flows}))
        return real(views, flows, *args)

    monkeypatch.setattr(photometric, "_recomputed_terms", spy)
    rng = np.random.default_rng(4 + draw)
    images = {v: tf.constant(rng.random((1, 16, 24, 3), dtype=np.float32)) for v in (1, 2, 3, 4)}
    flows = {p: tf.constant(rng.normal(0, 2, (1, 16, 24, 2)).astype(np.float32)) for p in PAIRS}
    masks = {p: tf.constant((rng.random((1, 16, 24, 1)) > 0.3).astype(np.float32)) for p in PAIRS}
    values = {}
    for setting in ("none", "photometric"):
        calls.clear()
        config = Config().override({"loss.recompute": setting, "train.stage": stage})
        if stage == 1:
            terms = teacher_loss(images, flows, masks, config)
        else:
            terms = student_loss(flows, flows, masks, config, student_masks=masks, images=images,
                                 photometric_weight=1.0)
        values[setting] = float(terms["photometric"])
        assert calls == ([[1, 2, 3, 4]] if setting == "photometric" else [])
    gap.check("L_p, relative", abs(values["photometric"] - values["none"]) / abs(values["none"]), 1e-6,
              "none (the same flows and masks in both)")


@pytest.mark.parametrize("text, value", [("true", "photometric"), ("yes", "photometric"),
                                         ("false", "none"), ("0", "none"),
                                         ("photometric", "photometric"), ("none", "none")])
def test_loss_recompute_reads_the_old_boolean_values(text, value):
    """``[loss] recompute`` names what it recomputes, like ``[model] recompute``; the boolean
    values of older config files still read, and anything else is a clear config error."""
    config = Config.from_string(f"[loss]\nrecompute = {text}\n")
    assert config.loss.recompute == value
    assert Config.from_string(config.to_string()).loss.recompute == value
    assert Config().override({"loss.recompute": value == "photometric"}).loss.recompute == value


def test_loss_recompute_rejects_other_values():
    with pytest.raises(ConfigError, match=r"recompute = 'all' is not one of \['none', 'photometric'\]"):
        Config.from_string("[loss]\nrecompute = all\n")
