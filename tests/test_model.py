"""PWCFlow / SelFlowNet structure, parameters, gradients, serialisation."""
import math

import numpy as np
import pytest
import tensorflow as tf

import flow2stereo_tf as f2s
from flow2stereo_tf.config import Config
from flow2stereo_tf.networks.layers import LEVELS
from flow2stereo_tf.networks.model_io import build_model, load_model, save_model


def _block_params(model):
    count = lambda layer: sum(int(np.prod(w.shape)) for w in layer.weights)
    blocks = {"feature_extractor": count(model.feature_extractor),
              "context_network": count(model.context_network)}
    for level, est in zip(LEVELS, model.estimators):
        blocks[f"estimator_level_{level}"] = count(est)
    return blocks


def test_ddflow_parameter_counts_match_the_released_checkpoint():
    model = f2s.PWCFlow()
    assert model.count_params() == 4_273_628
    assert _block_params(model) == {
        "feature_extractor": 1_022_160, "estimator_level_6": 649_602, "estimator_level_5": 575_874,
        "estimator_level_4": 539_010, "estimator_level_3": 502_146, "estimator_level_2": 465_282,
        "context_network": 519_554}


def test_selflow_parameter_counts_match_the_released_checkpoint():
    model = f2s.SelFlowNet()
    assert model.count_params() == 4_790_876
    assert _block_params(model) == {
        "feature_extractor": 1_022_160, "estimator_level_6": 745_218, "estimator_level_5": 671_490,
        "estimator_level_4": 634_626, "estimator_level_3": 597_762, "estimator_level_2": 560_898,
        "context_network": 558_722}


@pytest.mark.parametrize("size", [(37, 91), (64, 128), (70, 45)])
def test_output_keys_and_shapes_any_size(rng, size):
    h, w = size
    model = f2s.PWCFlow()
    ims = [rng.random((2, h, w, 3)).astype(np.float32) for _ in range(2)]
    out = model(ims, training=False)
    assert set(out) == {"level_6", "level_5", "level_4", "level_3", "level_2", "refined", "full_res"}
    for level in LEVELS:
        # SAME stride-2 convs give ceil sizes at every level
        hh, ww = h, w
        for _ in range(level):
            hh, ww = math.ceil(hh / 2), math.ceil(ww / 2)
        assert out[f"level_{level}"].shape == (2, hh, ww, 2)
    assert out["refined"].shape == out["level_2"].shape
    assert out["full_res"].shape == (2, h, w, 2)
    assert all(v.dtype == tf.float32 for v in out.values())


def test_batched_pyramid_equals_per_image_calls(rng, draw, gap):
    """Batch elements do not interact: the shared-pyramid batching changes nothing."""
    tf.keras.utils.set_random_seed(draw)
    model = f2s.PWCFlow()
    a = rng.random((2, 40, 72, 3)).astype(np.float32)
    b = rng.random((2, 40, 72, 3)).astype(np.float32)
    both = model([a, b])["full_res"].numpy()
    for i in range(2):
        single = model([a[i:i + 1], b[i:i + 1]])["full_res"].numpy()
        # oneDNN picks other kernels for batch 1 and 2 (summation order: ~1e-4 on flows of ~1 px);
        # an interaction between batch elements would change the flows by O(1).
        gap.check("full_res, max |batch 2 - batch 1| px", np.abs(both[i:i + 1] - single).max(), 1e-3,
                  "the warp's border rule (a sample past the last row reads 0) may flip")


def test_gradients_reach_every_weight(rng):
    model = f2s.PWCFlow()
    a = tf.constant(rng.random((1, 64, 64, 3)).astype(np.float32))
    b = tf.constant(rng.random((1, 64, 64, 3)).astype(np.float32))
    with tf.GradientTape() as tape:
        out = model([a, b], training=True)
        loss = tf.add_n([tf.reduce_sum(tf.square(v)) for v in out.values()])
    grads = tape.gradient(loss, model.trainable_variables)
    assert len(grads) == 98
    missing = [v.path for v, g in zip(model.trainable_variables, grads)
               if g is None or not np.any(g.numpy())]
    assert missing == []


def test_selflow_directions_swap_under_time_reversal(rng, draw, gap):
    """Shared estimator + swapped inputs: reversing time swaps forward and backward exactly."""
    tf.keras.utils.set_random_seed(draw)
    model = f2s.SelFlowNet()
    ims = [rng.random((1, 48, 80, 3)).astype(np.float32) for _ in range(3)]
    out = model(ims)
    rev = model(ims[::-1])
    assert set(out) == {"forward", "backward"}
    for key in ("level_4", "full_res"):
        for a, b in ((out["forward"], rev["backward"]), (out["backward"], rev["forward"])):
            gap.check(f"{key}, max |forward - reversed backward| px",
                      np.abs(a[key].numpy() - b[key].numpy()).max(), 1e-5, "none (the same ops on swapped inputs)")
    assert out["forward"]["full_res"].shape == (1, 48, 80, 2)


def test_bad_dilation_form_is_rejected():
    from flow2stereo_tf.networks.layers import FusedConv2D
    with pytest.raises(ValueError, match="dilation_form"):
        FusedConv2D(5, 3, dilation_form="im2col")


def test_get_config_from_config_round_trip():
    model = f2s.PWCFlow(correlation="extract_patches", normalize_images=True)
    clone = f2s.PWCFlow.from_config(model.get_config())
    assert clone.correlation_implementation == "extract_patches" and clone.normalize_images
    assert clone.count_params() == model.count_params()


def test_save_load_round_trip_identical_outputs(tmp_path, rng):
    model = f2s.PWCFlow()
    a = rng.random((1, 50, 70, 3)).astype(np.float32)
    b = rng.random((1, 50, 70, 3)).astype(np.float32)
    ref = model([a, b])["full_res"].numpy()
    # Keras weights
    model.save_weights(str(tmp_path / "w.weights.h5"))
    other = f2s.PWCFlow()
    other.load_weights(str(tmp_path / "w.weights.h5"))
    np.testing.assert_array_equal(other([a, b])["full_res"].numpy(), ref)
    # our model folder
    save_model(model, Config(), str(tmp_path / "model"))
    assert (tmp_path / "model" / "config.ini").is_file()
    np.testing.assert_array_equal(load_model(str(tmp_path / "model"))([a, b])["full_res"].numpy(), ref)
    # a tf.train checkpoint (what the training loop writes)
    tf.train.Checkpoint(model=model).save(str(tmp_path / "ckpts" / "ckpt"))
    np.testing.assert_array_equal(load_model(str(tmp_path / "ckpts"))([a, b])["full_res"].numpy(), ref)


def test_build_model_from_config():
    assert isinstance(build_model(Config().override({"model.architecture": "selflow"})), f2s.SelFlowNet)
    assert isinstance(build_model(Config()), f2s.PWCFlow)


def test_bad_inputs_are_rejected():
    model = f2s.PWCFlow()
    with pytest.raises(ValueError):
        model([np.zeros((1, 32, 32, 4), np.float32)] * 2)
    with pytest.raises(ValueError):
        model([np.zeros((1, 32, 32, 3), np.float32)] * 3)


def _native_forms():
    from flow2stereo_tf.hardware import native_dilation_supported
    return ["auto", "space_to_batch"] + (["native"] if native_dilation_supported() else [])


@pytest.mark.parametrize("form", _native_forms())
@pytest.mark.parametrize("stride,dilation,act", [(1, 1, True), (2, 1, True), (1, 4, True), (1, 1, False),
                                                 (1, 16, True)])
def test_fused_conv_matches_numpy_conv_and_lrelu(rng, stride, dilation, act, form):
    """FusedConv2D (conv2d -> bias_add -> leaky_relu, fused by Grappler) = TF 'SAME' conv + max(x, 0.2x),
    in every dilation form; its input and kernel gradients = the numpy adjoint of that conv."""
    from flow2stereo_tf.networks.layers import FusedConv2D

    from numpy_reference import conv2d_same_np, lrelu_np
    layer = FusedConv2D(5, 3, strides=stride, dilation_rate=dilation, padding="same", lrelu=act,
                        dilation_form=form)
    layer.build((None, None, None, 4))
    kernel = rng.normal(size=(3, 3, 4, 5)).astype(np.float32)
    bias = rng.normal(size=(5,)).astype(np.float32)
    layer.set_weights([kernel, bias])
    x = rng.normal(size=(2, 11, 13, 4)).astype(np.float32)
    pre = conv2d_same_np(x, kernel, bias, stride, dilation)
    ref = lrelu_np(pre) if act else pre
    got = tf.function(layer)(x).numpy()  # in a graph, where the fusion happens
    np.testing.assert_allclose(got, ref, rtol=1e-4, atol=1e-4)
    # Gradients of sum(g * y): the conv is linear in x and in the kernel, so the adjoint is
    # the conv's own numpy form applied to unit inputs, summed against the upstream g.
    g = rng.normal(size=ref.shape).astype(np.float32)
    g_pre = g * np.where(pre > 0, 1.0, 0.2) if act else g

    @tf.function
    def grads(x_):
        with tf.GradientTape() as tape:
            tape.watch(x_)
            y = layer(x_)
        return tape.gradient(y, [x_, layer.kernel], output_gradients=tf.constant(g))

    dx, dk = (t.numpy() for t in grads(tf.constant(x)))
    zero_bias = np.zeros_like(bias)
    ref_dk = np.zeros_like(kernel)
    for idx in np.ndindex(kernel.shape):
        unit = np.zeros_like(kernel)
        unit[idx] = 1.0
        ref_dk[idx] = np.sum(g_pre * conv2d_same_np(x, unit, zero_bias, stride, dilation))
    np.testing.assert_allclose(dk, ref_dk, rtol=1e-3, atol=1e-3)
    probe = [(0, 0, 0, 0), (1, 5, 6, 2), (0, 10, 12, 3), (1, 3, 9, 1)]
    for idx in probe:
        unit = np.zeros_like(x)
        unit[idx] = 1.0
        ref_dx = np.sum(g_pre * conv2d_same_np(unit, kernel, zero_bias, stride, dilation))
        np.testing.assert_allclose(dx[idx], ref_dx, rtol=1e-3, atol=1e-3)
    clone = FusedConv2D.from_config(layer.get_config())
    assert clone.lrelu == act and clone.strides == layer.strides and clone.dilation_form == form
