"""Mixed precision: the float32 flow path inside a 16-bit network, and dynamic loss scaling.

References: numpy in float64 (the conv, the bilinear warp, the cost volume, the bias sum, Adam's
update), the float32 network with the same weights (the context network's gradient), and exact values
(the loss scale's halvings and its doubling after 2000 finite steps).
"""
import keras
import numpy as np
import pytest
import tensorflow as tf

from flow2stereo_tf.config import Config
from flow2stereo_tf.networks.layers import FusedConv2D
from flow2stereo_tf.networks.precision import FLOW_PATH_PIECES, float32_pieces, precision_policy
from flow2stereo_tf.networks.pwc_net import PWCFlow
from flow2stereo_tf.ops.occlusion import occlusion

from numpy_reference import conv2d_same_np, cost_volume_np, warp_np


def _bf16(x):
    """float64 values of x rounded to bfloat16."""
    return tf.cast(tf.cast(x, tf.bfloat16), tf.float64).numpy()


def _model(policy, pieces=True, size=(32, 64), seed=0):
    keras.utils.set_random_seed(seed)
    with precision_policy(policy):
        model = PWCFlow(float32_flow_path=pieces)
        model([tf.zeros([1, *size, 3])] * 2)
    return model


def test_pieces_setting():
    assert float32_pieces(True) == set(FLOW_PATH_PIECES) == float32_pieces("all")
    assert float32_pieces(False) == frozenset() == float32_pieces("none")
    assert float32_pieces("warp,cost_volume") == {"warp", "cost_volume"}
    with pytest.raises(ValueError, match="unknown"):
        float32_pieces(["warp", "coordinates"])


def test_under_float32_the_pieces_change_no_bit(rng):
    """The float32 network is the same computation with or without the float32 pieces (its
    parity with the TF1 goldens is tests/test_tf1_parity.py): outputs and gradients bit-equal."""
    a, b = (tf.constant(rng.uniform(size=(2, 32, 64, 3)).astype(np.float32)) for _ in range(2))
    results = []
    for pieces in (True, False):
        model = _model("float32", pieces)
        with tf.GradientTape() as tape:
            out = model([a, b])
            loss = tf.reduce_sum(out["full_res"] * tf.sin(out["full_res"]))
        grads = tape.gradient(loss, model.trainable_variables)
        results.append(({k: v.numpy() for k, v in out.items()}, [g.numpy() for g in grads]))
    (o1, g1), (o2, g2) = results
    assert all(np.array_equal(o1[k], o2[k]) for k in o1)
    assert len(g1) == len(g2) and all(np.array_equal(x, y) for x, y in zip(g1, g2))


def test_which_layers_compute_in_float32_under_mixed_bfloat16():
    model = _model("mixed_bfloat16")
    for est in model.estimators:
        assert [c.compute_dtype for c in est.convs] == ["bfloat16"] * 5 + ["float32"]
    convs = model.context_network.convs
    assert [c.compute_dtype for c in convs] == ["bfloat16"] * 6 + ["float32"]
    assert {c.compute_dtype for c in model.feature_extractor.convs} == {"bfloat16"}
    assert model.correlation.compute_dtype == "float32"
    assert all(v.dtype == "float32" for v in model.trainable_variables)
    off = _model("mixed_bfloat16", False)
    assert off.estimators[0].convs[-1].compute_dtype == "bfloat16"
    assert off.correlation.compute_dtype == "bfloat16"


@pytest.mark.parametrize("pieces,bound", [(True, 1e-5), (False, None)])
def test_the_flow_conv_of_a_bf16_estimator_computes_in_float32(rng, pieces, bound):
    """The level's flow = float64 numpy conv of the (16-bit) conv5 features with the float32
    kernel, to float32 precision; a bf16 flow conv (the pieces off) rounds it to 8 bits."""
    model = _model("mixed_bfloat16", pieces)
    est = model.estimators[-1]  # level 2
    x = tf.constant(rng.normal(size=(2, 8, 16, est.in_channels)).astype(np.float32))
    net, flow = est(tf.cast(x, tf.bfloat16))
    conv = est.convs[-1]
    ref = conv2d_same_np(tf.cast(net, tf.float64).numpy(), conv.kernel.numpy().astype(np.float64),
                         conv.bias.numpy().astype(np.float64))
    err = np.abs(tf.cast(flow, tf.float64).numpy() - ref).max() / np.abs(ref).max()
    if bound is not None:
        assert flow.dtype == tf.float32 and err < bound
    else:
        assert flow.dtype == tf.bfloat16 and err > 1e-4  # the reference tells the two apart


def test_the_warp_of_16bit_features_samples_in_float32(rng):
    """Sub-pixel sampling of bf16 features at column ~60 (a bf16 coordinate there steps by 0.25
    px): the float32 warp equals numpy's bilinear warp of the same bf16 values in float64."""
    model = _model("mixed_bfloat16")
    feats = tf.cast(rng.normal(size=(1, 8, 64, 5)).astype(np.float32), tf.bfloat16)
    flow = rng.uniform(-3, 3, size=(1, 8, 64, 2)).astype(np.float32)
    out = model._warp_features(feats, tf.constant(flow))
    ref = warp_np(tf.cast(feats, tf.float64).numpy(), flow.astype(np.float64))
    assert out.dtype == tf.float32
    np.testing.assert_allclose(out.numpy(), ref, atol=2e-6 * np.abs(ref).max())
    off = _model("mixed_bfloat16", False)._warp_features(feats, tf.constant(flow))
    assert off.dtype == tf.bfloat16 and np.abs(tf.cast(off, tf.float64).numpy() - ref).max() > 1e-3


def test_the_cost_volume_sums_channels_in_float32(rng):
    model = _model("mixed_bfloat16")
    x1, x2 = (rng.normal(size=(1, 6, 40, 96)).astype(np.float32) for _ in range(2))
    x1 /= np.linalg.norm(x1, axis=3, keepdims=True)
    x2 /= np.linalg.norm(x2, axis=3, keepdims=True)
    cv = model.correlation(list(model._cost_volume_inputs(tf.constant(x1), tf.constant(x2))))
    ref = cost_volume_np(x1.astype(np.float64), x2.astype(np.float64))
    assert cv.dtype == tf.float32
    np.testing.assert_allclose(cv.numpy(), ref, atol=1e-6)


def test_occlusion_of_16bit_flows_is_the_float32_check(rng):
    fw = tf.cast(rng.normal(scale=3, size=(1, 16, 32, 2)), tf.bfloat16)
    bw = tf.cast(rng.normal(scale=3, size=(1, 16, 32, 2)), tf.bfloat16)
    got = occlusion(fw, bw)
    ref = occlusion(tf.cast(fw, tf.float32), tf.cast(bw, tf.float32))
    assert all(g.dtype == tf.float32 and np.array_equal(g.numpy(), r.numpy()) for g, r in zip(got, ref))


@pytest.mark.parametrize("fixed", [True, False])
def test_a_16bit_conv_sums_its_bias_gradient_in_float32(rng, fixed):
    """dL/dbias = sum over pixels of dL/d(pre-activation), numpy float64 from the layer's own
    output signs and the bf16-rounded upstream gradient.  TensorFlow's CPU BiasAddGrad sums in
    bfloat16 (the fixed=False case: ~6 % off here), the float32 sum is off by bf16's rounding."""
    x = rng.normal(size=(12, 16, 48, 16)).astype(np.float32)
    w = (rng.normal(size=(12, 16, 48, 32)) + 0.02).astype(np.float32)
    keras.utils.set_random_seed(0)
    with precision_policy("mixed_bfloat16"):
        conv = FusedConv2D(32, 3, padding="same", lrelu=True, float32_bias_gradient=fixed)
        conv.build((None, None, None, 16))
        with tf.GradientTape() as tape:
            y = conv(tf.constant(x))
            loss = tf.reduce_sum(tf.cast(y, tf.float32) * w)
        gb = tape.gradient(loss, conv.bias).numpy().astype(np.float64)
    y = tf.cast(y, tf.float64).numpy()
    ref = (_bf16(w) * np.where(y > 0, 1.0, 0.2)).sum(axis=(0, 1, 2))
    err = np.linalg.norm(gb - ref) / np.linalg.norm(ref)
    if fixed:
        assert err < 4e-3
    else:
        assert err > 2e-2


def _stage_gradients(model, images):
    """{stage: gradient} of one stage-1 step (12 pairs, L_p without masks), a stage being the
    first part of the variables' paths (feature_extractor, estimator_level_N, context_network)."""
    from flow2stereo_tf.losses.teacher import teacher_loss
    from flow2stereo_tf.networks.all_pairs import forward_all_pairs
    cfg = Config().override({"loss.use_occlusion": False, "loss.weight_quadrilateral": 0.0,
                             "loss.weight_triangle": 0.0}).loss
    with tf.GradientTape() as tape:
        flows = {k: v["full_res"] for k, v in forward_all_pairs(model, images).items()}
        loss = teacher_loss(images, flows, {k: tf.ones_like(v[..., :1]) for k, v in flows.items()},
                            cfg)["total"]
    grads = tape.gradient(loss, model.trainable_variables)
    stages = {}
    for v, g in zip(model.trainable_variables, grads):
        stages.setdefault(v.path.split("/")[0], []).append(g.numpy().astype(np.float64).ravel())
    return {k: np.concatenate(v) for k, v in stages.items()}


def _world_views(root, size, seed=0):
    """The 4 views of the first sample of a 1-scene synthetic world, [1, H, W, 3] in [0, 1]."""
    from flow2stereo_tf.data.io import read_image
    from flow2stereo_tf.data.kitti import find_multiview_samples
    from flow2stereo_tf.data.synthetic import render_world
    render_world(str(root), scenes=1, size=size, seed=seed, correspondences="first")
    sample = find_multiview_samples(str(root), ("training",))[0]
    return [tf.constant(read_image(p)[None].astype(np.float32) / 255.0) for p in sample.paths]


def test_the_float32_flow_path_keeps_the_context_networks_gradient(tmp_path, draw):
    """One stage-1 step (12 pairs, L_p, random weights) of a 64x192 world sample under
    mixed_bfloat16 against the float32 network with the same weights: the context network's
    gradient (relative L2).  Its dilated convs' bias gradients are summed over every pixel, which
    TensorFlow's CPU BiasAddGrad does in bfloat16 without the float32 pieces.  Measured over two
    samples on native AVX512_BF16 and on oneDNN's bf16 emulation (ONEDNN_MAX_CPU_ISA=AVX512_CORE),
    docs/runs/bf16_gradients_kinds.json: 0.007-0.034 with the pieces, 0.376-0.390 without, a
    decade apart (the Zen 3 record, docs/runs/bf16_gradients.json: 0.009 and 0.38); the bound
    sits between.  The other stages do not separate the two (the 16-bit convs' own rounding,
    1-5 % with the pieces and 2-13 % without, depends on the kind), so they are not bounded here:
    each piece is tested against its float32 definition above."""
    images = _world_views(tmp_path / "world", (64, 192), seed=draw)  # other worlds in tolerance sweeps
    ref = _stage_gradients(_model("float32", size=(64, 192)), images)["context_network"]
    errors = {}
    for pieces in (True, False):
        got = _stage_gradients(_model("mixed_bfloat16", pieces, size=(64, 192)), images)["context_network"]
        errors[pieces] = np.linalg.norm(got - ref) / np.linalg.norm(ref)
    assert errors[True] < 0.11 < errors[False], errors


class _ScalarTask:
    """What TrainStep asks of a task: per-example losses.  loss = sum(Dense(x)), Dense computing
    in the model's float16: dL/dkernel = x * loss scale, which overflows float16 (65504) for
    x = 4 at the scales 2^15 and 2^14 and not at 2^13."""

    def per_example_losses(self, model, batch, phase, micro_batch):
        return {"total": tf.reduce_sum(tf.cast(model(batch["x"]), tf.float32), axis=1)}


def _fp16_scalar_step(task):
    """(TrainStep, optimizer, kernel) of a one-weight mixed_float16 model: a dense [2] -> [1]
    layer of ones under a LossScaleOptimizer, trained on ``task``."""
    from flow2stereo_tf.training.optimizer import StaircaseSchedule, make_optimizer
    from flow2stereo_tf.training.step import TrainStep
    tc = Config().override({"train.precision": "mixed_float16", "train.batch_size": 1,
                            "train.learning_rate": 1e-2, "train.epsilon": 1.0}).train
    with precision_policy("mixed_float16"):
        model = keras.Sequential([keras.Input((2,)), keras.layers.Dense(1, use_bias=False,
                                                                         kernel_initializer="ones")])
        opt = make_optimizer(tc)
    step = TrainStep(task, model, opt, tf.Variable(0, dtype=tf.int64),
                     tf.distribute.get_strategy(), tc, StaircaseSchedule.from_config(tc))
    return step, opt, model.trainable_variables[0]


def test_dynamic_loss_scaling_skips_overflowing_steps_and_recovers():
    step, opt, kernel = _fp16_scalar_step(_ScalarTask())
    assert isinstance(opt, keras.optimizers.LossScaleOptimizer)
    big = {"x": tf.constant([[4.0, 0.5]])}
    scales = []
    for _ in range(2):  # 4 x 2^15 and 4 x 2^14 overflow float16: skipped, the scale halves
        _, _, bad = step(big, {})
        assert int(bad) == 0  # an expected overflow, not a divergence
        assert np.array_equal(kernel.numpy(), np.ones((2, 1), np.float32))
        scales.append(float(opt.dynamic_scale.numpy()))
    assert scales == [2.0 ** 14, 2.0 ** 13]
    step(big, {})  # 4 x 2^13 = 32768 fits: applied, with the unscaled gradient (4, 0.5)
    g = np.array([4.0, 0.5])
    lr_t = 1e-2 * np.sqrt(1 - 0.999) / (1 - 0.9)  # Adam's first step (t = 1: skips do not count)
    expected = 1.0 - lr_t * (0.1 * g) / (np.sqrt(0.001 * g ** 2) + 1.0)
    np.testing.assert_allclose(kernel.numpy()[:, 0], expected, rtol=1e-6)
    assert float(opt.dynamic_scale.numpy()) == 2.0 ** 13
    small = {"x": tf.constant([[0.25, 0.5]])}
    for _ in range(1999):  # 2000 finite steps in a row (this one included) double the scale
        step(small, {})
    assert float(opt.dynamic_scale.numpy()) == 2.0 ** 14
    assert np.isfinite(kernel.numpy()).all()


class _NaNGradientTask:
    """loss = sum(y) + sum(sqrt(0 * y + c)), y = Dense(x) in float16: finite for every c >= 0,
    and for c = 0 the gradient is 0 * inf = NaN (not an overflow: no scale makes it finite)."""

    def per_example_losses(self, model, batch, phase, micro_batch):
        y = tf.cast(model(batch["x"]), tf.float32)
        return {"total": tf.reduce_sum(y, axis=1) + tf.reduce_sum(tf.sqrt(0.0 * y + batch["c"]), axis=1)}


def test_dynamic_loss_scaling_skips_nan_gradients_and_reports_them_once_the_scale_is_below_1():
    """A NaN gradient with a finite loss is skipped like an overflow (the kernel unchanged, the
    scale halved); a finite step after it is applied; NaN at every scale down to 1 is a
    divergence (the step's bad flag), not 150 more silent halvings towards a scale of 0."""
    from flow2stereo_tf.training.step import MIN_LOSS_SCALE
    step, opt, kernel = _fp16_scalar_step(_NaNGradientTask())
    x = tf.constant([[0.25, 0.5]])
    nan, finite = {"x": x, "c": tf.constant([[0.0]])}, {"x": x, "c": tf.constant([[1.0]])}
    terms, _, bad = step(nan, {})
    assert np.isfinite(float(terms["total"])) and int(bad) == 0
    assert np.array_equal(kernel.numpy(), np.ones((2, 1), np.float32))
    assert float(opt.dynamic_scale.numpy()) == 2.0 ** 14
    _, _, bad = step(finite, {})  # dL/dkernel = x (the sqrt term's gradient is 0 here)
    assert int(bad) == 0 and float(opt.dynamic_scale.numpy()) == 2.0 ** 14
    g = np.array([0.25, 0.5])
    lr_t = 1e-2 * np.sqrt(1 - 0.999) / (1 - 0.9)
    expected = 1.0 - lr_t * (0.1 * g) / (np.sqrt(0.001 * g ** 2) + 1.0)
    np.testing.assert_allclose(kernel.numpy()[:, 0], expected, rtol=1e-6)
    assert MIN_LOSS_SCALE == 1.0
    flags = []
    for _ in range(15):  # 2^14 -> 2^-1: the last halving takes the scale below 1
        _, _, bad = step(nan, {})
        flags.append(int(bad))
    assert flags == [0] * 14 + [1]
    assert float(opt.dynamic_scale.numpy()) == 0.5
    np.testing.assert_allclose(kernel.numpy()[:, 0], expected, rtol=1e-6)  # nothing applied
