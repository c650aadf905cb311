"""ops.warp, ops.flow_resize and the cost volume against the TF1 goldens and numpy references."""
import os

import numpy as np
import pytest
import tensorflow as tf

from flow2stereo_tf.networks.layers import Correlation
from flow2stereo_tf.ops import cost_volume, flow_resize, warp
from flow2stereo_tf.ops.correlation import IMPLEMENTATIONS

from numpy_reference import cost_volume_adjoint_np, cost_volume_np, flow_resize_np, l2n_np, warp_np

GOLDEN_FLIPS = "none: the golden inputs, one per case (the warp's floor on the same flows)"
WARP_CASES = ["border_positions", "const_minus_1p25_x", "const_minus_half", "const_right_1p5",
              "integer_flow", "random_large", "random_small_batch2", "zero_flow"]


@pytest.mark.parametrize("case", WARP_CASES)
def test_warp_matches_tf1_golden(golden_dir, case, gap):
    load = lambda s: np.load(os.path.join(golden_dir, "warp_cases", f"{case}_{s}.npy"))
    out = warp(load("img"), load("flow")).numpy()
    gap.check("warp vs TF1, max", np.abs(out - load("out")).max(), 1e-5, GOLDEN_FLIPS)


@pytest.mark.parametrize("case", WARP_CASES)
def test_warp_gradients_match_tf1_golden(golden_dir, case, gap):
    """Gradients reach the flow (through the weights) and the image (through the gather)."""
    load = lambda s: np.load(os.path.join(golden_dir, "warp_cases", f"{case}_{s}.npy"))
    img, flow, cot = (tf.constant(load(s)) for s in ("img", "flow", "R"))
    with tf.GradientTape() as tape:
        tape.watch([img, flow])
        loss = tf.reduce_sum(warp(img, flow) * cot)
    g_img, g_flow = tape.gradient(loss, [img, flow])
    gap.check("warp's flow gradient vs TF1, max", np.abs(g_flow.numpy() - load("grad_flow")).max(), 1e-5,
              GOLDEN_FLIPS)
    # parity_notes.md: image gradients scatter four corner terms that can cancel;
    # tolerance 1e-5 + 4 eps32 * L1 of the scattered |weight * cotangent|.
    l1 = _scattered_l1(load("img"), load("flow"), load("R"))
    err = np.abs(g_img.numpy() - load("grad_img"))
    gap.check("warp's image gradient vs TF1, max of |err| / (1e-5 + 4 eps L1)",
              np.max(err / (1e-5 + 4 * np.finfo(np.float32).eps * l1)), 1.0, GOLDEN_FLIPS)


def _scattered_l1(img, flow, cot):
    b, h, w, c = img.shape
    l1 = np.zeros_like(img, dtype=np.float64)
    for n in range(b):
        for y in range(h):
            for x in range(w):
                sx, sy = x + flow[n, y, x, 0], y + flow[n, y, x, 1]
                x0, y0 = int(sx), int(sy)
                cx = [min(max(v, 0), w - 1) for v in (x0, x0 + 1)]
                cy = [min(max(v, 0), h - 1) for v in (y0, y0 + 1)]
                wts = {(cy[0], cx[0]): (cx[1] - sx) * (cy[1] - sy), (cy[1], cx[0]): (cx[1] - sx) * (sy - cy[0]),
                       (cy[0], cx[1]): (sx - cx[0]) * (cy[1] - sy), (cy[1], cx[1]): (sx - cx[0]) * (sy - cy[0])}
                for (yy, xx), wt in wts.items():
                    l1[n, yy, xx] += np.abs(wt * cot[n, y, x])
    return l1


def test_warp_numpy_rule_random_and_edge_cases(rng):
    h, w = 7, 9
    img = rng.random((2, h, w, 3)).astype(np.float32)
    flow = rng.uniform(-4, 4, (2, h, w, 2)).astype(np.float32)
    # Edge cases: -1 < s < 0 (extrapolation), s exactly at W-1, s <= -1, last row / column.
    flow[0, 0, 0] = (-0.5, -0.25)
    flow[0, 1, 0] = (-1.0, 0.0)
    flow[0, 2, 3] = (w - 1 - 3, 0.0)
    flow[0, 3, 4] = (w - 1 - 4 + 0.5, 0.0)
    np.testing.assert_allclose(warp(img, flow).numpy(), warp_np(img, flow), atol=2e-6)


def test_warp_zero_flow_zeroes_last_row_and_column(rng):
    img = rng.random((1, 5, 6, 2)).astype(np.float32) + 1.0
    out = warp(img, np.zeros((1, 5, 6, 2), np.float32)).numpy()
    assert np.all(out[0, -1] == 0) and np.all(out[0, :, -1] == 0)
    np.testing.assert_array_equal(out[0, :-1, :-1], img[0, :-1, :-1])


def test_warp_minus_half_extrapolates_linearly():
    img = np.arange(6, dtype=np.float32).reshape(1, 1, 6, 1) * 2.0 + 1.0  # 1,3,5,...
    img = np.repeat(img, 3, axis=1)
    flow = np.zeros((1, 3, 6, 2), np.float32)
    flow[..., 0] = -0.5
    out = warp(img, flow).numpy()
    # column 0 samples x = -0.5: truncation gives corners 0 and 1 -> 1 + (-0.5) * 2 = 0
    assert out[0, 0, 0, 0] == pytest.approx(0.0, abs=1e-6)
    assert out[0, 0, 2, 0] == pytest.approx(4.0, abs=1e-6)


def test_warp_gradient_reaches_flow(rng):
    img = tf.constant(rng.random((1, 6, 7, 3)).astype(np.float32))
    flow = tf.Variable(rng.uniform(-1, 1, (1, 6, 7, 2)).astype(np.float32))
    with tf.GradientTape() as tape:
        loss = tf.reduce_sum(warp(img, flow))
    g = tape.gradient(loss, flow).numpy()
    assert np.isfinite(g).all() and np.abs(g).sum() > 0


RESIZE_CASES = ["bilinear_2x4_to_4x7", "bilinear_4x7_to_7x13", "bilinear_13x25_to_25x50",
                "bilinear_25x50_to_100x200", "bilinear_16x40_to_64x160", "nearest_7x9_to_12x20",
                "nearest_64x128_to_38x125"]


@pytest.mark.parametrize("case", RESIZE_CASES)
def test_flow_resize_matches_tf1_golden(golden_dir, case, gap):
    load = lambda s: np.load(os.path.join(golden_dir, "resize_cases", f"{case}_{s}.npy"))
    x, out = load("in"), load("out")
    method = "nearest" if case.startswith("nearest") else "bilinear"
    gap.check("flow_resize vs TF1, max", np.abs(flow_resize(x, out.shape[1:3], method).numpy() - out).max(),
              1e-5, GOLDEN_FLIPS)
    gap.check("flow_resize vs TF1, max", np.abs(flow_resize(x, out.shape[1:3], method, scale=False).numpy()
                                                - load("out_noscale")).max(), 1e-5, GOLDEN_FLIPS)


def test_flow_resize_numpy_reference_and_ratio_rule(rng):
    flow = rng.normal(size=(1, 5, 7, 2)).astype(np.float32)
    out = flow_resize(flow, (10, 13)).numpy()
    np.testing.assert_allclose(out, flow_resize_np(flow, 10, 13), atol=1e-5)
    const = np.ones((1, 4, 6, 2), np.float32)
    got = flow_resize(const, (9, 13)).numpy()
    # plain size ratios out/in, not (out-1)/(in-1)
    np.testing.assert_allclose(got[..., 0], 13 / 6, atol=1e-6)
    np.testing.assert_allclose(got[..., 1], 9 / 4, atol=1e-6)


@pytest.mark.parametrize("case", ["b1_7x9x5", "b2_6x11x16"])
@pytest.mark.parametrize("impl", IMPLEMENTATIONS)
def test_cost_volume_matches_tf1_golden(golden_dir, case, impl, gap):
    load = lambda s: np.load(os.path.join(golden_dir, "cost_volume_cases", f"{case}_{s}.npy"))
    out = cost_volume(load("x1"), load("x2"), implementation=impl).numpy()
    gap.allclose("cost volume vs TF1", out, load("cv"), 1e-7, 1e-5, GOLDEN_FLIPS)


@pytest.mark.parametrize("shape", [(1, 5, 7, 3), (2, 9, 4, 6), (1, 3, 13, 2)])
@pytest.mark.parametrize("impl", IMPLEMENTATIONS)
def test_correlation_layer_vs_brute_force(rng, shape, impl):
    x1 = rng.normal(size=shape).astype(np.float32)
    x2 = rng.normal(size=shape).astype(np.float32)
    ref = cost_volume_np(l2n_np(x1), l2n_np(x2))
    out = Correlation(implementation=impl)([x1, x2]).numpy()
    assert out.shape == shape[:3] + (81,)
    np.testing.assert_allclose(out, ref, atol=2e-5)
    # without normalisation: raw channel sums, no division by C
    raw = Correlation(implementation=impl, normalize=False)([x1, x2]).numpy()
    np.testing.assert_allclose(raw, cost_volume_np(x1, x2), rtol=1e-5, atol=1e-4)


@pytest.mark.parametrize("shape", [(1, 4, 32, 3), (1, 3, 33, 2), (2, 5, 70, 4), (1, 1, 1, 2)])
@pytest.mark.parametrize("impl", IMPLEMENTATIONS)
def test_cost_volume_across_tile_boundaries(rng, shape, impl):
    """Widths at, just past and well past the matmul form's 32-column tile (and 1x1)."""
    x1 = rng.normal(size=shape).astype(np.float32)
    x2 = rng.normal(size=shape).astype(np.float32)
    out = cost_volume(x1, x2, normalize=False, implementation=impl).numpy()
    np.testing.assert_allclose(out, cost_volume_np(x1, x2), rtol=1e-5, atol=1e-4)


@pytest.mark.parametrize("impl", IMPLEMENTATIONS)
def test_cost_volume_gradients_vs_brute_force(rng, impl):
    """Training differentiates the cost volume: every implementation's gradients."""
    shape = (1, 4, 37, 3)
    x1 = tf.constant(rng.normal(size=shape).astype(np.float32))
    x2 = tf.constant(rng.normal(size=shape).astype(np.float32))
    g = rng.normal(size=shape[:3] + (81,)).astype(np.float32)
    with tf.GradientTape() as tape:
        tape.watch([x1, x2])
        loss = tf.reduce_sum(cost_volume(x1, x2, normalize=False, implementation=impl) * g)
    d1, d2 = tape.gradient(loss, [x1, x2])
    r1, r2 = cost_volume_adjoint_np(x1.numpy(), x2.numpy(), g)
    np.testing.assert_allclose(d1.numpy(), r1, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(d2.numpy(), r2, rtol=1e-4, atol=1e-4)


def test_matmul_cost_volume_other_displacements_and_tiles(rng):
    """max_displacement and tile are free: d = 1 and 9 (wider than a small tile), tiles 4 and 7."""
    from flow2stereo_tf.ops.correlation import cost_volume_matmul
    x1 = rng.normal(size=(1, 6, 23, 3)).astype(np.float32)
    x2 = rng.normal(size=(1, 6, 23, 3)).astype(np.float32)
    for d, tile in [(1, 4), (9, 7), (4, 7)]:
        np.testing.assert_allclose(cost_volume_matmul(x1, x2, d, tile=tile).numpy(),
                                   cost_volume_np(x1, x2, d), rtol=1e-5, atol=1e-4)


@pytest.mark.parametrize("d, tile, shape", [(4, 32, (2, 5, 70, 4)), (1, 4, (1, 6, 23, 3)),
                                           (9, 7, (1, 6, 23, 3)), (4, 32, (1, 1, 1, 2))])
def test_matmul_cost_volume_written_gradient_vs_brute_force(rng, d, tile, shape):
    """The hand-written backward of the matmul form (not autodiff) against the numpy adjoint,
    across tile boundaries, displacements wider than a tile, batch 2, and in a tf.function
    with unknown H and W."""
    from flow2stereo_tf.ops.correlation import cost_volume_matmul
    x1 = tf.constant(rng.normal(size=shape).astype(np.float32))
    x2 = tf.constant(rng.normal(size=shape).astype(np.float32))
    g = rng.normal(size=shape[:3] + ((2 * d + 1) ** 2,)).astype(np.float32)
    r1, r2 = cost_volume_adjoint_np(x1.numpy(), x2.numpy(), g, d)

    @tf.function(input_signature=[tf.TensorSpec([None, None, None, shape[3]])] * 2)
    def grads(a, b):
        with tf.GradientTape() as tape:
            tape.watch([a, b])
            loss = tf.reduce_sum(cost_volume_matmul(a, b, d, tile=tile) * g)
        return tape.gradient(loss, [a, b])

    d1, d2 = grads(x1, x2)
    np.testing.assert_allclose(d1.numpy(), r1, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(d2.numpy(), r2, rtol=1e-4, atol=1e-4)


def test_matmul_cost_volume_gradient_keeps_bfloat16(rng):
    from flow2stereo_tf.ops.correlation import cost_volume_matmul
    x1 = tf.constant(rng.normal(size=(1, 4, 40, 8)), tf.bfloat16)
    x2 = tf.constant(rng.normal(size=(1, 4, 40, 8)), tf.bfloat16)
    with tf.GradientTape() as tape:
        tape.watch([x1, x2])
        loss = tf.reduce_sum(tf.cast(cost_volume_matmul(x1, x2), tf.float32))
    d1, d2 = tape.gradient(loss, [x1, x2])
    assert d1.dtype == d2.dtype == tf.bfloat16
    r1, r2 = cost_volume_adjoint_np(tf.cast(x1, tf.float32).numpy(), tf.cast(x2, tf.float32).numpy(),
                                    np.ones((1, 4, 40, 81), np.float32))
    np.testing.assert_allclose(tf.cast(d1, tf.float32).numpy(), r1, rtol=0.05, atol=0.3)
    np.testing.assert_allclose(tf.cast(d2, tf.float32).numpy(), r2, rtol=0.05, atol=0.3)


def test_cost_volume_dynamic_shape_graph(rng):
    """The matmul form inside a tf.function with unknown H and W (SavedModel signatures)."""
    fn = tf.function(lambda a, b: cost_volume(a, b, normalize=False, implementation="matmul"),
                     input_signature=[tf.TensorSpec([None, None, None, 3])] * 2)
    for shape in [(1, 6, 40, 3), (2, 3, 9, 3)]:
        x1 = rng.normal(size=shape).astype(np.float32)
        x2 = rng.normal(size=shape).astype(np.float32)
        np.testing.assert_allclose(fn(x1, x2).numpy(), cost_volume_np(x1, x2), rtol=1e-5, atol=1e-4)


def test_correlation_channel_order(rng):
    """Channel k = (dy+4)*9 + (dx+4): a one-hot x2 pixel lights exactly that channel."""
    x1 = np.zeros((1, 11, 11, 1), np.float32)
    x2 = np.zeros((1, 11, 11, 1), np.float32)
    x1[0, 5, 5, 0] = 1.0
    x2[0, 5 + 2, 5 - 3, 0] = 1.0  # dy = +2, dx = -3
    out = cost_volume(x1, x2, normalize=False).numpy()[0, 5, 5]
    assert np.argmax(out) == (2 + 4) * 9 + (-3 + 4) and out.sum() == 1.0


def test_correlation_config_round_trip():
    layer = Correlation(max_displacement=3, normalize=False, implementation="matmul")
    clone = Correlation.from_config(layer.get_config())
    assert (clone.max_displacement, clone.normalize, clone.implementation) == (3, False, "matmul")
    with pytest.raises(ValueError):
        Correlation(implementation="cuda")
