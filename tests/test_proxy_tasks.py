"""the proxy tasks: exact target transforms, nearest-neighbour masks, noise design.

References are independent of the code under test: numpy slicing, scipy bilinear
sampling for the warp error, an analytic affine flow, a numpy nearest-neighbour
resize, and the synthetic world's exact correspondence maps.
"""
import numpy as np
import pytest
import tensorflow as tf
from scipy.ndimage import map_coordinates

from flow2stereo_tf.config import SelfSupervisionConfig
from flow2stereo_tf.training.stage2 import proxy_tasks as pt

PAIRS = [(1, 3), (1, 2), (3, 1), (2, 4), (1, 4), (4, 2)]


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    """One 4-view sample of the synthetic world with its exact maps (64x160)."""
    from flow2stereo_tf.data.synthetic import render_world
    root = tmp_path_factory.mktemp("world")
    render_world(str(root), scenes=1, size=(64, 160), seed=3, correspondences="first")
    z = np.load(root / "correspondences" / "000000_00.npz")
    images = {v: z[f"image_{v}"].astype(np.float32)[None] / 255.0 for v in (1, 2, 3, 4)}
    flows = {p: z[f"flow_{p[0]}_{p[1]}"][None] for p in PAIRS}
    masks = {p: z[f"valid_{p[0]}_{p[1]}"][None, ..., None].astype(np.float32) for p in PAIRS}
    return {"images": images, "flows": flows, "masks": masks}


def as_tf(example):
    return {g: {k: tf.constant(v) for k, v in items.items()} for g, items in example.items()}


def as_np(example):
    return {g: {k: np.asarray(v) for k, v in items.items()} for g, items in example.items()}


def warp_error(example, pair):
    """Mean |I_i - I_j(p + w)| over mask pixels whose match lies inside I_j (scipy bilinear)."""
    i, j = pair
    im1, im2 = example["images"][i][0], example["images"][j][0]
    flow, mask = example["flows"][pair][0], example["masks"][pair][0, ..., 0] > 0.5
    h, w = mask.shape
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)
    sx, sy = xs + flow[..., 0], ys + flow[..., 1]
    inside = mask & (sx >= 0) & (sx <= w - 1) & (sy >= 0) & (sy <= h - 1)
    warped = np.stack([map_coordinates(im2[..., c].astype(np.float64), [sy, sx], order=1)
                       for c in range(3)], -1)
    return float(np.abs(im1 - warped)[inside].mean()), int(inside.sum())


# ----------------------------------------------------------------------------- crop
def test_crop_is_one_window_for_everything_and_keeps_flows(world):
    out = as_np(pt.crop_patch(as_tf(world), 5, 17, 40, 96))
    for g in ("images", "flows", "masks"):
        for k, v in world[g].items():
            np.testing.assert_array_equal(out[g][k], v[:, 5:45, 17:113])


def test_random_crop_offsets_are_ddflow_exclusive_and_deterministic():
    seen_y, seen_x = set(), set()
    for s in range(300):
        oy, ox = pt.patch_offsets(tf.constant([s, 1], tf.int64), 10, 12, 7, 8)
        seen_y.add(int(oy)), seen_x.add(int(ox))
    assert seen_y == {0, 1, 2} and seen_x == {0, 1, 2, 3}  # maxval size - patch excluded
    a = pt.random_patch_crop(as_tf({"images": {1: np.random.rand(1, 30, 40, 3)}}), tf.constant([4, 2], tf.int64), 20, 24)
    b = pt.random_patch_crop(as_tf({"images": {1: np.random.rand(1, 30, 40, 3)}}), tf.constant([4, 2], tf.int64), 20, 24)
    assert a["images"][1].shape == (1, 20, 24, 3) == b["images"][1].shape


def test_crop_keeps_the_exact_flows_mapping_image_1_onto_image_2(world):
    base = {p: warp_error(world, p) for p in PAIRS}
    for s in range(3):
        out = as_np(pt.random_patch_crop(as_tf(world), tf.constant([s, 9], tf.int64), 48, 112))
        assert out["images"][1].shape[1:3] == (48, 112)
        for p in PAIRS:
            err, n = warp_error(out, p)
            assert n > 100
            # Same pixels, same samples: the level of the uncropped image (small slack: the
            # subset of pixels whose match stays inside the crop differs).
            assert err <= 1.3 * base[p][0] + 0.01, (p, err, base[p])
    # The test has power: a flow cut with a different window does not map the images.
    shifted = as_np(pt.crop_patch(as_tf(world), 0, 0, 48, 112))
    wrong = as_np(pt.crop_patch(as_tf(world), 8, 24, 48, 112))
    shifted["flows"] = wrong["flows"]
    # (Flow pairs only: the world's two cameras differ in response, so stereo pairs have a
    # photometric floor that hides the effect.)
    temporal = [(1, 3), (3, 1), (2, 4)]
    assert np.mean([warp_error(shifted, p)[0] for p in temporal]) > 2 * np.mean([base[p][0] for p in temporal])


# ----------------------------------------------------------------------------- scale
@pytest.mark.parametrize("factor", [0.5, 0.7])
def test_scale_keeps_the_exact_flows_mapping_image_1_onto_image_2(world, factor):
    size = pt.scaled_size(64, 160, factor)
    out = as_np(pt.scale(as_tf(world), size))
    h, w = int(size[0]), int(size[1])
    assert out["images"][1].shape == (1, h, w, 3) and out["flows"][(1, 3)].shape == (1, h, w, 2)
    unscaled_flow = {"images": out["images"], "masks": out["masks"],
                     "flows": {p: np.asarray(pt.resize_flow_exact(world["flows"][p], size)) / factor
                               for p in PAIRS}}
    for p in PAIRS:
        base, _ = warp_error(world, p)
        err, n = warp_error(out, p)
        assert n > 50
        assert err <= 1.5 * base + 0.015, (p, err, base)
    # Power: targets left at the original pixel scale do not map the scaled images.
    temporal = [(1, 3), (3, 1), (2, 4)]
    bad = np.mean([warp_error(unscaled_flow, p)[0] for p in temporal])
    good = np.mean([warp_error(out, p)[0] for p in temporal])
    assert bad > 1.5 * good


def test_resize_flow_exact_on_an_affine_field():
    h, w, hh, ww = 30, 50, 17, 23
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)
    a = np.array([0.3, -0.1, 4.0, 0.05, 0.2, -2.0])
    flow = np.stack([a[0] * xs + a[1] * ys + a[2], a[3] * xs + a[4] * ys + a[5]], -1)[None]
    out = pt.resize_flow_exact(tf.constant(flow, tf.float32), [hh, ww]).numpy()[0]
    # A pixel x' of the output sits at x = x' (w-1)/(ww-1) of the input; its match moves by
    # the same factor: w'(x') = r * w(x'/r).
    rx, ry = (ww - 1) / (w - 1), (hh - 1) / (h - 1)
    ys2, xs2 = np.mgrid[0:hh, 0:ww].astype(np.float64)
    x, y = xs2 / rx, ys2 / ry
    ref = np.stack([rx * (a[0] * x + a[1] * y + a[2]), ry * (a[3] * x + a[4] * y + a[5])], -1)
    np.testing.assert_allclose(out, ref, atol=2e-4)


def nearest_align_corners_np(mask, h, w):
    """TF1 resize_nearest_neighbor(align_corners=True): src = round(dst * (in-1)/(out-1))."""
    ih, iw = mask.shape[1:3]
    # float32 arithmetic as the kernel: at exact halves (e.g. 45 * 159/90) float64 would
    # round the other way.
    src = lambda n, src_n: np.minimum(np.floor(  # noqa: E731
        np.arange(n, dtype=np.float32) * np.float32((src_n - 1) / (n - 1)) + np.float32(0.5)
    ).astype(int), src_n - 1)
    sy, sx = src(h, ih), src(w, iw)
    return mask[:, sy][:, :, sx]


@pytest.mark.parametrize("size", [(37, 91), (20, 33), (64, 160)])
def test_masks_are_scaled_with_nearest_neighbour(world, size):
    rng = np.random.default_rng(0)
    masks = {p: (rng.random((1, 64, 160, 1)) < 0.5).astype(np.float32) for p in PAIRS[:2]}
    masks[PAIRS[2]] = world["masks"][PAIRS[2]]
    out = pt.scale({"images": {}, "flows": {}, "masks": {p: tf.constant(m) for p, m in masks.items()}},
                   tf.constant(size))
    for p, m in masks.items():
        got = out["masks"][p].numpy()
        assert set(np.unique(got)) <= {0.0, 1.0}
        np.testing.assert_array_equal(got, nearest_align_corners_np(m, *size))


def test_random_scale_probability_and_range(world):
    sizes = set()
    for s in range(20):
        out = pt.random_scale(as_tf(world), tf.constant([s, 5], tf.int64), 1.0, 0.5, 0.8)
        h, w = out["images"][1].shape[1:3]
        assert 32 <= h <= 52 and 80 <= w <= 128
        sizes.add((h, w))
    assert len(sizes) > 3
    same = pt.random_scale(as_tf(world), tf.constant([1, 5], tf.int64), 0.0)
    np.testing.assert_array_equal(same["flows"][(1, 3)].numpy(), world["flows"][(1, 3)])


# ----------------------------------------------------------------------------- noise
def noisy_batch(b=3, h=40, w=64, seed=1):
    rng = np.random.default_rng(seed)
    images = {v: tf.constant(rng.random((b, h, w, 3)), tf.float32) for v in (1, 2, 3, 4)}
    seeds = tf.constant([[7, k] for k in range(b)], tf.int64)
    return images, seeds


def test_superpixel_noise_hits_one_target_view_in_a_few_regions():
    images, seeds = noisy_batch()
    b, h, w = 3, 40, 64
    rng = np.random.default_rng(2)
    flows = {(1, 2): tf.constant(rng.normal(size=(b, h, w, 2)), tf.float32)}
    masks = {(1, 2): tf.ones((b, h, w, 1))}
    out, regions = pt.random_noise({"images": images, "flows": flows, "masks": masks}, seeds,
                                   probability=1.0, num_regions=3, num_cells=20)
    np.testing.assert_array_equal(out["flows"][(1, 2)].numpy(), flows[(1, 2)].numpy())
    np.testing.assert_array_equal(out["masks"][(1, 2)].numpy(), masks[(1, 2)].numpy())
    for v in images:  # the reference-role images stay clean
        np.testing.assert_array_equal(out["images"][v].numpy(), images[v].numpy())
    targets = out["target_images"]
    for n in range(b):
        changed = [v for v in images if not np.array_equal(targets[v][n], images[v][n])]
        assert len(changed) == 1  # exactly one view of each example is corrupted
        v = changed[0]
        diff = np.any(targets[v][n].numpy() != images[v][n].numpy(), -1)
        region = regions[v][n, ..., 0].numpy() > 0
        assert np.all(region[diff])  # nothing changes outside the noised region
        assert 0.03 < region.mean() < 0.5  # 3 of 20 cells
        assert 0.0 <= targets[v][n].numpy().min() and targets[v][n].numpy().max() <= 1.0
        for u in images:
            if u != v:
                assert not regions[u][n].numpy().any()


class _RoleModel:
    """Pyramid = the images themselves; estimate returns the two images each pair got."""

    def __init__(self):
        self.pyramid_batches = []

    def pyramid(self, images):
        self.pyramid_batches.append(images.shape[0])
        return {2: images}

    def estimate(self, features_1, features_2, image_size):
        return {"reference": features_1[2], "target": features_2[2]}


def test_noise_is_only_in_the_second_image_of_a_pair():
    from flow2stereo_tf.training.stage2.task import student_forward
    from flow2stereo_tf.views import PAIRS as ALL_PAIRS

    images, seeds = noisy_batch(b=3)
    example, regions = pt.random_noise({"images": images}, seeds, probability=1.0,
                                       num_regions=3, num_cells=20)
    model = _RoleModel()
    out = student_forward(model, example)
    assert model.pyramid_batches == [8 * 3]  # the pyramid runs on the clean and the target views
    for b in range(3):
        (k,) = [v for v in images if regions[v][b].numpy().any()]
        clean = {v: images[v][b].numpy() for v in images}
        # The noisy image straight from the noise function on the clean view.
        noisy = pt.superpixel_noise(images[k][b], seeds[b], 3, 20)[0].numpy()
        assert np.abs(noisy - clean[k]).max() > 0.1
        for i, j in ALL_PAIRS:
            np.testing.assert_array_equal(out[(i, j)]["reference"][b].numpy(), clean[i])
            np.testing.assert_array_equal(out[(i, j)]["target"][b].numpy(),
                                          noisy if j == k else clean[j])
    # Without noise the pyramid runs once on the 4 views and both roles see them.
    plain, _ = pt.random_noise({"images": images}, seeds, probability=0.0)
    out = student_forward(model, plain)
    assert model.pyramid_batches[-1] == 4 * 3 and "target_images" not in plain
    np.testing.assert_array_equal(out[(2, 1)]["target"].numpy(), images[1].numpy())


def test_noise_probability_zero_and_none_are_identity():
    images = {v: tf.random.uniform((2, 16, 16, 3), seed=v) for v in (1, 2, 3, 4)}
    seeds = tf.constant([[1, 2], [3, 4]], tf.int64)
    for kw in ({"probability": 0.0}, {"noise_type": "none", "probability": 1.0}):
        out, _ = pt.random_noise({"images": images}, seeds, **kw)
        assert "target_images" not in out
        for v in images:
            np.testing.assert_array_equal(out["images"][v].numpy(), images[v].numpy())


def test_gaussian_noise_distribution():
    img = tf.fill([1, 64, 64, 3], 0.5)
    out, regions = pt.random_noise({"images": {v: img for v in (1, 2, 3, 4)}},
                                   tf.constant([[5, 6]], tf.int64), probability=1.0,
                                   noise_type="gaussian", std=0.05)
    changed = [v for v in (1, 2, 3, 4) if regions[v].numpy().any()]
    assert len(changed) == 1
    d = out["target_images"][changed[0]].numpy() - 0.5
    assert abs(d.mean()) < 0.005 and abs(d.std() - 0.05) < 0.005


def test_apply_proxy_tasks_is_deterministic_and_follows_config(world):
    cfg = SelfSupervisionConfig(crop_probability=1.0, patch_height=48, patch_width=96,
                                noise_probability=1.0, scale_probability=1.0, scale_min=0.5,
                                scale_max=0.9)
    seeds = tf.constant([[11, 3]], tf.int64)
    a, _ = pt.apply_proxy_tasks(as_tf(world), seeds, cfg)
    b, _ = pt.apply_proxy_tasks(as_tf(world), seeds, cfg)
    for p in PAIRS:
        np.testing.assert_array_equal(a["flows"][p].numpy(), b["flows"][p].numpy())
    h, w = a["images"][1].shape[1:3]
    assert 24 <= h <= 44 and 48 <= w <= 87
    off = SelfSupervisionConfig(crop_probability=0.0, noise_probability=0.0, scale_probability=0.0)
    same, _ = pt.apply_proxy_tasks(as_tf(world), seeds, off)
    np.testing.assert_array_equal(same["images"][2].numpy(), world["images"][2])


def confident_bilinear_np(flow, mask, h, w):
    """Reference: align_corners bilinear of [H, W, 2] from the pixels where mask [H, W] is 1,
    the 4 weights renormalised over the confident ones, u, v times (w-1)/(W-1), (h-1)/(h-1)."""
    ih, iw = mask.shape
    out = np.full((h, w, 2), np.nan)
    for y in range(h):
        for x in range(w):
            sy, sx = y * (ih - 1) / (h - 1), x * (iw - 1) / (w - 1)
            y0, x0 = int(np.floor(sy)), int(np.floor(sx))
            y1, x1 = min(y0 + 1, ih - 1), min(x0 + 1, iw - 1)
            fy, fx = sy - y0, sx - x0
            corners = [(y0, x0, (1 - fy) * (1 - fx)), (y0, x1, (1 - fy) * fx),
                       (y1, x0, fy * (1 - fx)), (y1, x1, fy * fx)]
            total = sum(wt for cy, cx, wt in corners if mask[cy, cx])
            if total > 0:
                out[y, x] = sum(wt * flow[cy, cx] for cy, cx, wt in corners if mask[cy, cx]) / total
    return out * np.array([(w - 1) / (iw - 1), (h - 1) / (ih - 1)])


@pytest.mark.parametrize("unconfident_value", [0.0, 50.0])  # the oracle's 0, a teacher's outlier
def test_scaled_confident_targets_come_from_confident_pixels_only(unconfident_value):
    rng = np.random.default_rng(3)
    ih, iw, h, w = 24, 40, 13, 27
    mask = rng.random((ih, iw)) < 0.7
    flow = np.where(mask[..., None], rng.normal(0, 3, (ih, iw, 2)), unconfident_value)
    out = pt.scale({"images": {}, "flows": {(1, 3): tf.constant(flow[None], tf.float32)},
                    "masks": {(1, 3): tf.constant(mask[None, ..., None], tf.float32)}},
                   tf.constant([h, w]))
    confident = out["masks"][(1, 3)].numpy()[0, ..., 0] > 0.5
    np.testing.assert_array_equal(
        confident, nearest_align_corners_np(mask[None, ..., None], h, w)[0, ..., 0])
    ref = confident_bilinear_np(flow, mask, h, w)
    assert confident.sum() > 100 and not np.isnan(ref[confident]).any()
    np.testing.assert_allclose(out["flows"][(1, 3)].numpy()[0][confident], ref[confident],
                               atol=1e-4)


def test_a_pixel_with_no_confident_neighbour_gets_the_plain_blend():
    """Where all 4 bilinear neighbours are unconfident the target keeps the plain blend (its mask
    is 0 there, so it is no target either way), not 0 or a division by a zero weight."""
    from numpy_reference import resize_bilinear_align_corners_np
    rng = np.random.default_rng(5)
    ih, iw, h, w = 24, 40, 13, 27
    mask = np.ones((ih, iw), bool)
    mask[4:16, 8:30] = False  # a block wider than a bilinear footprint: outputs inside it see no confident pixel
    flow = rng.normal(0, 3, (ih, iw, 2)) + 20.0
    out = pt.resize_flow_confident(tf.constant(flow[None], tf.float32),
                                   tf.constant(mask[None, ..., None], tf.float32), [h, w]).numpy()[0]
    none_confident = np.isnan(confident_bilinear_np(flow, mask, h, w)[..., 0])
    assert none_confident.sum() > 20
    plain = resize_bilinear_align_corners_np(flow[None], h, w)[0] * np.array([(w - 1) / (iw - 1),
                                                                              (h - 1) / (ih - 1)])
    np.testing.assert_allclose(out[none_confident], plain[none_confident], atol=1e-4)
