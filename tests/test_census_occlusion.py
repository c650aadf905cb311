"""Census transform / soft Hamming / border mask / fb occlusion against the TF1 goldens and numpy.

Tolerances follow parity_notes.md: 3x the original's own spread (numerical_spread.json),
pooled per output over both sizes, both directions and both rerun variants, floor 1e-5;
max, 99.9th percentile and median are each checked, so a real bug (which moves most
pixels) fails on the median even where the max spread is large.  Occlusion maps may
flip only where the golden |occ_margin| < 1e-4.
"""

import numpy as np
import pytest
import tensorflow as tf

from flow2stereo_tf.errors import ShapeError
from flow2stereo_tf.ops.census import (
    border_mask,
    census_distance,
    census_distance_to,
    census_distance_to_grey,
    census_transform,
    census_transform_grey,
    soft_hamming,
)
from flow2stereo_tf.ops.census_fused import census_distance_fused
from flow2stereo_tf.ops.occlusion import occlusion, occlusion_margin
from flow2stereo_tf.ops.warp import warp

from conftest import golden_path

CASES = ["ddflow_128x256", "ddflow_100x200"]
FLOOR = 1e-5


def _load(case, name):
    return np.load(golden_path(case, name + ".npy"))


def _pooled(spread, pattern_parts):
    """Max over variants and matching files of (max_abs, p999_abs, median_abs)."""
    out = np.zeros(3)
    found = False
    for variant in spread.values():
        for path, entry in variant["files"].items():
            if all(part in path for part in pattern_parts):
                found = True
                out = np.maximum(out, [entry["max_abs"], entry["p999_abs"], entry["median_abs"]])
    assert found, f"no spread entry for {pattern_parts}"
    return out


MARGIN_FLIPS = "fb-check thresholds: only pixels within 1e-4 of the threshold may flip"

def _assert_within_spread(gap, ours, golden, spread_stats, what, flips="none (the golden inputs)"):
    """|ours - golden| within 3x TF1's own spread (floor FLOOR): max, 99.9th percentile, median."""
    diff = np.abs(np.asarray(ours, np.float64) - np.asarray(golden, np.float64)).ravel()
    measured = np.array([diff.max(), np.percentile(diff, 99.9), np.median(diff)])
    allowed = np.maximum(3.0 * spread_stats, FLOOR)
    for stat, m, a in zip(("max", "99.9th percentile", "median"), measured, allowed):
        gap.check(f"{what} vs TF1, {stat}", m, a, flips)
    return measured


# ------------------------------------------------------------------ numpy references

def census_np(image, max_distance=3):
    """Spec 4b in float64: grey*255 (0.2989/0.5870/0.1140), zero-padded 7x7, t = d/sqrt(.81+d^2)."""
    img = np.asarray(image, np.float64)
    grey = (img[..., 0] * 0.2989 + img[..., 1] * 0.5870 + img[..., 2] * 0.1140) * 255.0
    b, h, w = grey.shape
    r = max_distance
    pad = np.zeros((b, h + 2 * r, w + 2 * r))
    pad[:, r:r + h, r:r + w] = grey
    out = []
    for dy in range(-r, r + 1):
        for dx in range(-r, r + 1):
            d = pad[:, r + dy:r + dy + h, r + dx:r + dx + w] - grey
            out.append(d / np.sqrt(0.81 + d * d))
    return np.stack(out, axis=-1)


def hamming_np(t1, t2):
    d = (t1 - t2) ** 2
    return (d / (0.1 + d)).sum(-1, keepdims=True)


def occlusion_np(fw, bw, a1=0.01, a2=0.5):
    from numpy_reference import warp_np
    bw_w = warp_np(bw, fw)
    lsq = lambda x: (x ** 2).sum(-1, keepdims=True)
    return (lsq(fw + bw_w) > a1 * (lsq(fw) + lsq(bw_w)) + a2).astype(np.float32)


# ------------------------------------------------------------------ unit tests vs numpy

def test_census_transform_matches_numpy_and_channel_order(rng):
    img = rng.uniform(0, 1, (2, 9, 11, 3)).astype(np.float32)
    t = census_transform(img).numpy()
    assert t.shape == (2, 9, 11, 49)
    np.testing.assert_allclose(t, census_np(img), atol=1e-4)  # float32 grey: ~1e-5 grey levels
    # Channel 24 is the centre (always 0); channel 0 is the (-3, -3) neighbour.
    assert np.all(t[..., 24] == 0)
    t5 = census_transform(img, max_distance=2).numpy()
    assert t5.shape[-1] == 25
    np.testing.assert_allclose(t5, census_np(img, 2), atol=1e-4)


def test_soft_hamming_matches_numpy(rng):
    a = rng.uniform(-1, 1, (1, 5, 6, 49)).astype(np.float32)
    b = rng.uniform(-1, 1, (1, 5, 6, 49)).astype(np.float32)
    np.testing.assert_allclose(soft_hamming(a, b).numpy(), hamming_np(a, b), rtol=1e-5)
    assert soft_hamming(a, a).numpy().max() == 0


def test_census_distance_to_matches_numpy(rng):
    ref = rng.uniform(0, 1, (2, 9, 11, 3)).astype(np.float32)
    img = rng.uniform(0, 1, (2, 9, 11, 3)).astype(np.float32)
    for r in (3, 2):
        got = census_distance_to(census_transform(ref, r), img, r).numpy()
        want = hamming_np(census_np(ref, r), census_np(img, r))
        assert got.shape == (2, 9, 11, 1)
        np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("max_distance", [3, 2])
def test_census_distance_to_gradient_matches_finite_differences(rng, max_distance):
    # The hand-written backward against float64 central differences of the numpy census
    # distance, for both inputs, with a random weighting of the output pixels.  Grey
    # differences of a few levels keep every pixel in the steep part of the ternary map.
    h, w = 7, 8
    ref = rng.uniform(0.3, 0.7, (1, h, w, 3))
    img = rng.uniform(0.3, 0.7, (1, h, w, 3))
    weights = rng.uniform(0.5, 1.5, (1, h, w, 1))
    t_ref64 = census_np(ref, max_distance).astype(np.float64)

    def objective(t_ref, image):
        return float((hamming_np(t_ref, census_np(image, max_distance)) * weights).sum())

    t_ref = tf.Variable(t_ref64.astype(np.float32))
    image = tf.Variable(img.astype(np.float32))
    with tf.GradientTape() as tape:
        out = census_distance_to(t_ref, image, max_distance)
        loss = tf.reduce_sum(out * weights.astype(np.float32))
    g_t, g_img = (g.numpy() for g in tape.gradient(loss, [t_ref, image]))

    eps = 1e-4
    for idx in [(0, 0, 0, 0), (0, 3, 4, 1), (0, 6, 7, 2), (0, 2, 5, 0), (0, 5, 1, 2)]:
        up, down = img.copy(), img.copy()
        up[idx] += eps
        down[idx] -= eps
        numeric = (objective(t_ref64, up) - objective(t_ref64, down)) / (2 * eps)
        assert g_img[idx] == pytest.approx(numeric, rel=2e-3, abs=1e-3), idx
    for idx in [(0, 0, 0, 0), (0, 3, 4, 24), (0, 6, 7, 10), (0, 2, 5, 3)]:
        up, down = t_ref64.copy(), t_ref64.copy()
        up[idx] += eps
        down[idx] -= eps
        numeric = (objective(up, img) - objective(down, img)) / (2 * eps)
        assert g_t[idx] == pytest.approx(numeric, rel=2e-3, abs=1e-3), idx


@pytest.mark.parametrize("max_distance", [3, 2])
def test_fused_census_distance_matches_numpy_and_finite_differences(rng, max_distance):
    # The XLA-fused distance of two grey images ([loss] census_kernel = xla) against the float64
    # numpy census, and its gradients for both inputs against central differences.
    h, w = 7, 8
    ref = rng.uniform(0.3, 0.7, (1, h, w, 3))
    img = rng.uniform(0.3, 0.7, (1, h, w, 3))
    weights = rng.uniform(0.5, 1.5, (1, h, w, 1))

    def grey_np(x):
        return (x[..., 0] * 0.2989 + x[..., 1] * 0.5870 + x[..., 2] * 0.1140)[..., None] * 255.0

    def objective(a, b):
        return float((hamming_np(census_np(a, max_distance), census_np(b, max_distance)) * weights).sum())

    g_ref = tf.Variable(grey_np(ref).astype(np.float32))
    g_img = tf.Variable(grey_np(img).astype(np.float32))
    with tf.GradientTape() as tape:
        out = census_distance_fused(g_ref, g_img, max_distance)
        loss = tf.reduce_sum(out * weights.astype(np.float32))
    d_ref, d_img = (g.numpy() for g in tape.gradient(loss, [g_ref, g_img]))
    want = hamming_np(census_np(ref, max_distance), census_np(img, max_distance))
    np.testing.assert_allclose(out.numpy(), want, rtol=1e-4, atol=1e-4)

    # A grey-level step of 1e-3 moves RGB by 1e-3 / 255 in every channel (grey weights sum to 1).
    eps = 1e-3 / 255.0
    for idx in [(0, 0, 0, 0), (0, 3, 4, 0), (0, 6, 7, 0), (0, 2, 5, 0)]:
        for grad, args, k in ((d_img, (ref, img), 1), (d_ref, (ref, img), 0)):
            up, down = [a.copy() for a in args], [a.copy() for a in args]
            up[k][idx[:3]] += eps
            down[k][idx[:3]] -= eps
            numeric = (objective(*up) - objective(*down)) / (2 * eps) / 255.0
            assert grad[idx] == pytest.approx(numeric, rel=2e-3, abs=1e-3), (k, idx)


def test_fused_census_distance_equals_the_tf_ops_one(rng):
    ref = rng.uniform(0, 255, (3, 12, 17, 1)).astype(np.float32)
    img = tf.Variable(rng.uniform(0, 255, (3, 12, 17, 1)).astype(np.float32))
    weights = rng.uniform(0.5, 1.5, (3, 12, 17, 1)).astype(np.float32)
    outs, grads = [], []
    for fn in (lambda: census_distance_to_grey(census_transform_grey(ref), img),
               lambda: census_distance_fused(ref, img)):
        with tf.GradientTape() as tape:
            out = fn()
            loss = tf.reduce_sum(out * weights)
        outs.append(out.numpy())
        grads.append(tape.gradient(loss, img).numpy())
    np.testing.assert_allclose(outs[1], outs[0], rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(grads[1], grads[0], rtol=1e-4, atol=1e-5 * np.abs(grads[0]).max())


def test_border_mask_shape_values_and_no_gradient():
    m = border_mask((2, 10, 12, 1)).numpy()
    assert m.shape == (2, 10, 12, 1)
    ref = np.zeros((10, 12))
    ref[3:7, 3:9] = 1
    assert np.array_equal(m[0, ..., 0], ref) and np.array_equal(m[1, ..., 0], ref)
    like = tf.zeros((1, 8, 9, 3))
    assert border_mask(like, width=2).numpy()[0, ..., 0].sum() == 4 * 5
    x = tf.Variable(tf.ones((1, 8, 8, 1)))
    with tf.GradientTape() as tape:
        y = tf.reduce_sum(border_mask(x) * 1.0)
    assert tape.gradient(y, x) is None


def test_census_rejects_wrong_channels():
    with pytest.raises(ShapeError):
        census_transform(tf.zeros((1, 8, 8, 1)))
    # The grey-level forms take one channel: an RGB image there is a mistake, not a batch.
    with pytest.raises(ShapeError):
        census_transform_grey(tf.zeros((1, 8, 8, 3)))
    with pytest.raises(ShapeError):
        census_distance_to_grey(tf.zeros((1, 8, 8, 49)), tf.zeros((1, 8, 8, 3)))
    with pytest.raises(ShapeError):
        census_distance_fused(tf.zeros((1, 8, 8, 1)), tf.zeros((1, 8, 8, 3)))


def test_occlusion_matches_numpy_strict_and_no_gradient(rng):
    fw = rng.uniform(-2, 2, (2, 12, 14, 2)).astype(np.float32)
    bw = rng.uniform(-2, 2, (2, 12, 14, 2)).astype(np.float32)
    occ_fw, occ_bw = occlusion(fw, bw)
    np.testing.assert_array_equal(occ_fw.numpy(), occlusion_np(fw, bw))
    np.testing.assert_array_equal(occ_bw.numpy(), occlusion_np(bw, fw))
    assert set(np.unique(occ_fw.numpy())) <= {0.0, 1.0}
    # Strictness: at equality (margin exactly 0) the pixel is NOT occluded.  Zero flow
    # with alpha2 = 0 gives |0|^2 > 0 -> False everywhere.
    z = np.zeros((1, 4, 5, 2), np.float32)
    assert occlusion(z, z, 0.01, 0.0)[0].numpy().sum() == 0
    v = tf.Variable(fw)
    with tf.GradientTape() as tape:
        s = tf.reduce_sum(occlusion(v, bw)[0])
    assert tape.gradient(s, v) is None


def test_occlusion_margin_sign_agrees_with_maps(rng):
    fw = rng.uniform(-2, 2, (1, 10, 12, 2)).astype(np.float32)
    bw = -fw + rng.normal(0, 0.6, fw.shape).astype(np.float32)
    occ_fw, occ_bw = occlusion(fw, bw)
    m_fw, m_bw = occlusion_margin(fw, bw)
    safe = np.abs(m_fw.numpy()) > 1e-5
    np.testing.assert_array_equal(occ_fw.numpy()[safe], (m_fw.numpy() > 0)[safe])
    safe = np.abs(m_bw.numpy()) > 1e-5
    np.testing.assert_array_equal(occ_bw.numpy()[safe], (m_bw.numpy() > 0)[safe])


# ------------------------------------------------------------------ TF1 goldens

@pytest.mark.parametrize("case", CASES)
def test_warped_images_match_golden(golden_dir, golden_spread, case, gap):
    spread = _pooled(golden_spread, ["_warp_by_"])
    img1, img2 = _load(case, "img1")[None], _load(case, "img2")[None]
    fw, bw = _load(case, "flow_fw_full_res"), _load(case, "flow_bw_full_res")
    _assert_within_spread(gap, warp(img2, fw), _load(case, "img2_warp_by_fw"), spread, "warped image")
    _assert_within_spread(gap, warp(img1, bw), _load(case, "img1_warp_by_bw"), spread, "warped image")


@pytest.mark.parametrize("case", CASES)
def test_census_distance_maps_match_golden(golden_dir, golden_spread, case, gap):
    spread = _pooled(golden_spread, ["census_dist_"])
    img1, img2 = _load(case, "img1")[None], _load(case, "img2")[None]
    fw, bw = _load(case, "flow_fw_full_res"), _load(case, "flow_bw_full_res")
    # The whole chain: our warp, our census, our Hamming distance.
    d_fw = census_distance(img1, warp(img2, fw)).numpy()
    d_bw = census_distance(img2, warp(img1, bw)).numpy()
    _assert_within_spread(gap, d_fw, _load(case, "census_dist_fw"), spread, "census distance")
    _assert_within_spread(gap, d_bw, _load(case, "census_dist_bw"), spread, "census distance")
    # And the float64 spec reference agrees on the golden warped image (independent check).
    ref = hamming_np(census_np(img1), census_np(_load(case, "img2_warp_by_fw")))
    assert np.median(np.abs(d_fw - ref)) < 1e-4


@pytest.mark.parametrize("case", CASES)
def test_border_mask_matches_golden(golden_dir, case):
    img1 = _load(case, "img1")[None]
    np.testing.assert_array_equal(border_mask(img1[..., :1]).numpy(), _load(case, "border_mask"))


@pytest.mark.parametrize("case", CASES)
def test_census_masks_match_golden(golden_dir, case, gap):
    fw, bw = _load(case, "flow_fw_full_res"), _load(case, "flow_bw_full_res")
    occ_fw, occ_bw = occlusion(fw, bw)
    bm = border_mask(fw).numpy()
    for name, occ, margin in (("fw", occ_fw, "occ_margin_fw"), ("bw", occ_bw, "occ_margin_bw")):
        golden = _load(case, f"census_mask_{name}_occlusion")
        ours = (1.0 - occ.numpy()) * bm
        flips = ours != golden
        gap.check("census masks vs TF1: the largest |fb margin| of a flipped pixel",
                  float(np.max(np.abs(_load(case, margin)[flips]), initial=0.0)), 1e-4, MARGIN_FLIPS)
        np.testing.assert_array_equal(bm, _load(case, f"census_mask_{name}_no_occlusion"))


def _occlusion_cases():
    cases = [("ddflow_128x256", "flow_fw_full_res", "flow_bw_full_res", "occ_fw", "occ_bw",
              "occ_margin_fw", "occ_margin_bw"),
             ("ddflow_100x200", "flow_fw_full_res", "flow_bw_full_res", "occ_fw", "occ_bw",
              "occ_margin_fw", "occ_margin_bw")]
    for name in ("consistent_shift", "noisy_inverse", "random_batch2"):
        cases.append(("occlusion_cases", f"{name}_flow_fw", f"{name}_flow_bw", f"{name}_occ_fw",
                      f"{name}_occ_bw", f"{name}_margin_fw", f"{name}_margin_bw"))
    return cases


@pytest.mark.parametrize("folder,ffw,fbw,ofw,obw,mfw,mbw", _occlusion_cases())
def test_occlusion_maps_match_golden(golden_dir, golden_spread, folder, ffw, fbw, ofw, obw, mfw, mbw, gap):
    fw, bw = _load(folder, ffw), _load(folder, fbw)
    occ = occlusion(fw, bw)
    margins = occlusion_margin(fw, bw)
    spread = _pooled(golden_spread, ["margin"])
    for ours, golden_occ, golden_margin, our_margin in zip(occ, (ofw, obw), (mfw, mbw), margins):
        g_occ, g_margin = _load(folder, golden_occ), _load(folder, golden_margin)
        flips = ours.numpy() != g_occ
        gap.check("occlusion vs TF1: the largest |fb margin| of a flipped pixel",
                  float(np.max(np.abs(g_margin[flips]), initial=0.0)), 1e-4, MARGIN_FLIPS)
        gap.check("occlusion vs TF1: flipped pixels", flips.sum(), max(2, 1e-3 * flips.size), MARGIN_FLIPS)
        _assert_within_spread(gap, our_margin, g_margin, spread, "fb margin", MARGIN_FLIPS)
    # The mixed cases really are mixed (the test would be weak on all-0 / all-1 maps).
    if folder == "occlusion_cases" and "consistent" not in ffw:
        frac = _load(folder, ofw).mean()
        assert 0.05 < frac < 0.95
