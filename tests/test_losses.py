"""Flow2Stereo losses: TF1 golden scalars, numpy references, exact-scene floors, invariances, gradients."""
import dataclasses

import numpy as np
import pytest
import tensorflow as tf

from flow2stereo_tf import losses as L
from flow2stereo_tf.config import LossConfig
from flow2stereo_tf.errors import ShapeError
from flow2stereo_tf.ops.warp import warp
from flow2stereo_tf.training.stage2 import self_supervision_loss

import analytic_scene as scene_lib
from analytic_scene import robust_np
from conftest import golden_path
from numpy_reference import warp_np

PSI0 = 0.01 ** 0.4  # 0.15848931924611134
CASES = ["ddflow_128x256", "ddflow_100x200"]


# ----------------------------------------------------------------------------- helpers

SAME = "none (the same inputs; no threshold between the two)"
MASKS_HELD = "none (the masks are given, not computed)"
TERMS = "teacher_loss terms vs the terms called alone"
GOLDEN_MASKS = "fb-check masks from the golden flows: a pixel at a threshold may flip"

def _exact(scene):
    """(images, flows, visible masks) of an analytic scene, batch 1, float32."""
    flows, visible = scene_lib.correspondences(scene)
    return (scene_lib.batch(scene_lib.render(scene)), scene_lib.batch(flows),
            scene_lib.batch(visible, channel=True))


def _exact_masks(flows, visible):
    """fb-check confidence x exact visibility (drops the few out-of-frame pixels the fb check
    cannot see, e.g. a 0.3-px flow leaving the image)."""
    conf = L.confidence_masks(flows)
    return {p: conf[p].numpy() * visible[p] for p in flows}


# Corners written out by hand (reference, stereo partner, temporal partner, opposite).
CORNERS_BY_HAND = [(1, 2, 3, 4), (2, 1, 4, 3), (3, 4, 1, 2), (4, 3, 2, 1)]


def geometric_np(flows, masks):
    """Eq. 13-16 in float64 from the paper's formulas, every corner / decomposition."""
    f = {p: np.asarray(v, np.float64) for p, v in flows.items()}
    m = {p: np.asarray(v, np.float64) for p, v in masks.items()}
    lq = lt = 0.0
    for a, b, c, d in CORNERS_BY_HAND:
        s_bd = warp_np(f[(b, d)], f[(a, b)])  # w_b->d at p_b
        s_cd = warp_np(f[(c, d)], f[(a, c)])  # w_c->d at p_c
        ab, ac, ad = f[(a, b)], f[(a, c)], f[(a, d)]
        ru = ab[..., 0] + s_bd[..., 0] - ac[..., 0] - s_cd[..., 0]
        rv = s_bd[..., 1] - ac[..., 1]
        lq += robust_np(np.stack([ru, rv], -1), m[(a, b)] * m[(a, c)] * m[(a, d)])
        r1 = np.stack([ad[..., 0] - s_bd[..., 0] - ab[..., 0], ad[..., 1] - s_bd[..., 1]], -1)
        lt += robust_np(r1, m[(a, b)] * m[(a, d)])
        r2 = np.stack([ad[..., 0] - s_cd[..., 0] - ac[..., 0], ad[..., 1] - ac[..., 1]], -1)
        lt += robust_np(r2, m[(a, c)] * m[(a, d)])
    return lq, lt


def _scalar_tol(golden_spread, key):
    """3x the original's relative spread for this scalar, pooled over sizes and variants; floor 1e-5."""
    suffix = key.split("/", 1)[1]
    rel = 0.0
    for variant in golden_spread.values():
        for k, v in variant["scalars_rel"].items():
            if k.startswith("ddflow_1") and k.split("/", 1)[1] == suffix:
                rel = max(rel, abs(v))
    return max(3.0 * rel, 1e-5)


# ----------------------------------------------------------------------------- psi / robust

def test_psi_and_robust_loss_match_numpy(rng):
    for channels in (1, 2, 3):
        diff = rng.normal(0, 2, (2, 7, 9, channels)).astype(np.float32)
        mask = (rng.uniform(size=(2, 7, 9, 1)) > 0.3).astype(np.float32)
        np.testing.assert_allclose(L.robust_loss(diff, mask).numpy(), robust_np(diff, mask),
                                   rtol=1e-5)
    np.testing.assert_allclose(L.psi(tf.constant([0.0, -1.0, 2.0])).numpy(),
                               [PSI0, 1.01 ** 0.4, 2.01 ** 0.4], rtol=1e-6)
    # Default mask = ones; normalisation 2 * sum(mask) + 1e-6 regardless of channels.
    z = np.zeros((1, 4, 5, 3), np.float32)
    np.testing.assert_allclose(L.robust_loss(z).numpy(), 3 * 20 * PSI0 / (2 * 20 + 1e-6), rtol=1e-6)
    # An empty mask gives 0 (0 / 1e-6), not NaN.
    assert L.robust_loss(z, np.zeros((1, 4, 5, 1), np.float32)).numpy() == 0.0
    with pytest.raises(ShapeError):
        L.robust_loss(z, np.zeros((1, 4, 5, 3), np.float32))


def test_floor_constants():
    assert abs(L.PSI_ZERO - 0.15848931924611134) < 1e-15
    assert abs(L.QUADRILATERAL_FLOOR - 0.6339572769844454) < 1e-12
    assert abs(L.TRIANGLE_FLOOR - 1.2679145539688907) < 1e-12


# ----------------------------------------------------------------------------- TF1 goldens

def _golden_pair(case):
    ld = lambda n: np.load(golden_path(case, n + ".npy"))
    return ld("img1")[None], ld("img2")[None], ld("flow_fw_full_res"), ld("flow_bw_full_res"), ld


@pytest.mark.parametrize("case", CASES)
def test_single_direction_terms_match_golden(golden_dir, golden_spread, scalars, case, gap):
    img1, img2, fw, bw, ld = _golden_pair(case)
    masks = L.confidence_masks({(1, 2): fw, (2, 1): bw})
    w2, w1 = warp(img2, fw), warp(img1, bw)
    ours = {
        "terms/census_fw_occlusion": L.census_loss(img1, w2, masks[(1, 2)]),
        "terms/census_bw_occlusion": L.census_loss(img2, w1, masks[(2, 1)]),
        "terms/census_fw_no_occlusion": L.census_loss(img1, w2),
        "terms/census_bw_no_occlusion": L.census_loss(img2, w1),
        "terms/census_fw_gtmask": L.census_loss(img1, w2, ld("gt_mask")[None]),
        "terms/photo_fw_occlusion": L.robust_loss(img1 - w2, masks[(1, 2)]),
        "terms/photo_bw_occlusion": L.robust_loss(img2 - w1, masks[(2, 1)]),
        "terms/photo_fw_no_occlusion": L.robust_loss(img1 - w2),
        "terms/photo_bw_no_occlusion": L.robust_loss(img2 - w1),
        "terms/photo_fw_gtmask": L.robust_loss(img1 - w2, ld("gt_mask")[None]),
    }
    for key, value in ours.items():
        golden = scalars[f"{case}/{key}"]
        rel = abs(float(value) - golden) / abs(golden)
        gap.check("loss scalars vs TF1, relative", rel, _scalar_tol(golden_spread, f"{case}/{key}"),
                  GOLDEN_MASKS)


@pytest.mark.parametrize("census_kernel", ["tf", "xla"])
@pytest.mark.parametrize("case", CASES)
def test_photometric_loss_sums_directions_like_compute_losses(golden_dir, golden_spread, scalars,
                                                              case, census_kernel, gap):
    img1, img2, fw, bw, _ = _golden_pair(case)
    images, flows = {1: img1, 2: img2}, {(1, 2): fw, (2, 1): bw}
    masks = L.confidence_masks(flows)
    census = lambda m: L.photometric_loss(images, flows, m, census_kernel=census_kernel)  # noqa: E731
    ours = {
        "losses/census/occlusion": census(masks),
        "losses/census/no_occlusion": census(None),
        "losses/abs_robust_mean/occlusion": L.photometric_loss(images, flows, masks, "abs_robust"),
        "losses/abs_robust_mean/no_occlusion": L.photometric_loss(images, flows, None, "abs_robust"),
    }
    for key, value in ours.items():
        golden = scalars[f"{case}/{key}"]
        rel = abs(float(value) - golden) / abs(golden)
        gap.check("loss scalars vs TF1, relative", rel, _scalar_tol(golden_spread, f"{case}/{key}"),
                  GOLDEN_MASKS)


@pytest.fixture(scope="module")
def scalars():
    import json
    with open(golden_path("scalars.json"), encoding="utf-8") as f:
        return json.load(f)


# ----------------------------------------------------------------------------- confidence maps

def test_confidence_masks_keys_and_values(rng):
    f = {(1, 2): rng.uniform(-2, 2, (1, 6, 7, 2)), (2, 1): rng.uniform(-2, 2, (1, 6, 7, 2)),
         (1, 3): rng.uniform(-2, 2, (1, 6, 7, 2))}
    f = {k: v.astype(np.float32) for k, v in f.items()}
    masks = L.confidence_masks(f)
    assert set(masks) == {(1, 2), (2, 1)}  # (1, 3) has no reverse
    from test_census_occlusion import occlusion_np
    np.testing.assert_array_equal(masks[(1, 2)].numpy(), 1 - occlusion_np(f[(1, 2)], f[(2, 1)]))
    np.testing.assert_array_equal(masks[(2, 1)].numpy(), 1 - occlusion_np(f[(2, 1)], f[(1, 2)]))


def _precision_recall(scene):
    _, flows, visible = _exact(scene)
    conf = L.confidence_masks(flows)
    pred = np.concatenate([1 - conf[p].numpy().ravel() for p in flows]) > 0.5
    gt = np.concatenate([1 - visible[p].ravel() for p in flows]) > 0.5
    tp = np.sum(pred & gt)
    return tp / max(pred.sum(), 1), tp / max(gt.sum(), 1), gt.mean()


@pytest.mark.parametrize("make,min_precision,min_recall", [
    (scene_lib.two_plane_scene, 0.99, 0.9),
    (scene_lib.moving_depth_scene, 0.85, 0.7),
])
def test_confidence_maps_mark_exact_occlusions(make, min_precision, min_recall):
    precision, recall, frac = _precision_recall(make())
    print(f"{make.__name__}: occluded {frac:.3f}, precision {precision:.4f}, recall {recall:.4f}")
    assert frac > 0.03
    assert precision >= min_precision and recall >= min_recall


# ----------------------------------------------------------------------------- L_q / L_t

@pytest.mark.parametrize("make", [scene_lib.smooth_scene, scene_lib.two_plane_scene])
def test_geometric_losses_sit_at_floor_on_exact_maps(make):
    _, flows, visible = _exact(make())
    masks = _exact_masks(flows, visible)
    out = L.geometric_losses(flows, masks)
    assert set(out) == {"quadrilateral", "triangle"}
    assert abs(float(out["quadrilateral"]) - L.QUADRILATERAL_FLOOR) < 1e-3
    assert abs(float(out["triangle"]) - L.TRIANGLE_FLOOR) < 1e-3
    # Each single term is psi(0) * 2S / (2S + 1e-6) for its mask sum S (here S >> 1).
    terms = L.geometric_terms(flows, masks)
    assert len(terms["quadrilateral"]) == 4 and len(terms["triangle"]) == 8
    for value in list(terms["quadrilateral"].values()) + list(terms["triangle"].values()):
        assert abs(float(value) - PSI0) < 1e-4
    # The fb-check masks alone (no ground truth) give the same floor on the integer scene.
    if make is scene_lib.two_plane_scene:
        out = L.geometric_losses(flows, L.confidence_masks(flows))
        assert abs(float(out["quadrilateral"]) - L.QUADRILATERAL_FLOOR) < 1e-3
        assert abs(float(out["triangle"]) - L.TRIANGLE_FLOOR) < 1e-3


def _bump(shape, amplitude, rng):
    """A smooth 2-channel perturbation [1,H,W,2]."""
    _, h, w, _ = shape
    y, x = np.mgrid[0:h, 0:w]
    field = np.stack([np.sin(x / 3.0 + rng.uniform(0, 6)), np.cos(y / 2.5 + rng.uniform(0, 6))], -1)
    return (amplitude * field[None]).astype(np.float32)


@pytest.mark.parametrize("pair", scene_lib.PAIRS)
def test_geometric_losses_grow_when_a_map_is_perturbed(pair, rng, gap):
    _, flows, visible = _exact(scene_lib.smooth_scene())
    masks = _exact_masks(flows, visible)  # held fixed: only the map values change
    base = L.geometric_losses(flows, masks)
    perturbed = dict(flows)
    perturbed[pair] = flows[pair] + _bump(flows[pair].shape, 0.7, rng)
    out = L.geometric_losses(perturbed, masks)
    # Every map is in some triangle; stereo and flow maps are in the quadrilaterals, the
    # cross maps only through their masks.
    assert float(out["triangle"]) > float(base["triangle"]) + 0.05
    if pair in ((1, 4), (4, 1), (2, 3), (3, 2)):
        gap.check("L_q with an unused map moved, |moved - base|",
                  abs(float(out["quadrilateral"]) - float(base["quadrilateral"])), 1e-6, MASKS_HELD)
    else:
        assert float(out["quadrilateral"]) > float(base["quadrilateral"]) + 0.05


def test_stereo_v_is_not_constrained_where_the_paper_drops_it(gap):
    """v_1->2 only moves the sampling point of w_2->4: on a constant-flow scene it changes nothing."""
    _, flows, visible = _exact(scene_lib.two_plane_scene())
    masks = _exact_masks(flows, visible)
    base = L.geometric_terms(flows, masks)
    perturbed = dict(flows)
    perturbed[(3, 4)] = flows[(3, 4)] + np.array([0, 0.4], np.float32)  # v of a stereo map
    out = L.geometric_terms(perturbed, masks)
    # Corner 1 reads w_3->4 only as u_3->4(p_t+1^l): its v is dropped (Eq. 10 / 14).
    unused = "terms with an unused v moved, |moved - base|"
    gap.check(unused, abs(float(out["quadrilateral"][1]) - float(base["quadrilateral"][1])), 1e-6, MASKS_HELD)
    gap.check(unused, abs(float(out["triangle"][((1, 4), 3)]) - float(base["triangle"][((1, 4), 3)])),
              1e-6, MASKS_HELD)
    # ... but corner 3, where 3->4 is the first (stereo) leg, feels it via the sampling point only;
    # the u component of w_3->4 enters corner 1 directly:
    perturbed[(3, 4)] = flows[(3, 4)] + np.array([0.4, 0], np.float32)
    out = L.geometric_terms(perturbed, masks)
    assert float(out["quadrilateral"][1]) > float(base["quadrilateral"][1]) + 0.05
    assert float(out["triangle"][((1, 4), 3)]) > float(base["triangle"][((1, 4), 3)]) + 0.05
    gap.check(unused, abs(float(out["triangle"][((1, 4), 2)]) - float(base["triangle"][((1, 4), 2)])),
              1e-6, MASKS_HELD)


def test_geometric_losses_match_numpy_reference(rng):
    _, flows, _ = _exact(scene_lib.moving_depth_scene())
    noisy = {p: f + rng.normal(0, 0.5, f.shape).astype(np.float32) for p, f in flows.items()}
    masks = {p: (rng.uniform(size=f.shape[:3] + (1,)) > 0.25).astype(np.float32)
             for p, f in flows.items()}
    out = L.geometric_losses(noisy, masks)
    lq, lt = geometric_np(noisy, masks)
    np.testing.assert_allclose(float(out["quadrilateral"]), lq, rtol=2e-5)
    np.testing.assert_allclose(float(out["triangle"]), lt, rtol=2e-5)
    assert lq > L.QUADRILATERAL_FLOOR + 0.3 and lt > L.TRIANGLE_FLOOR + 0.3
    # The single families and the skip flags.
    np.testing.assert_allclose(float(L.quadrilateral_loss(noisy, masks)), lq, rtol=2e-5)
    np.testing.assert_allclose(float(L.triangle_loss(noisy, masks)), lt, rtol=2e-5)
    assert float(L.geometric_losses(noisy, masks, quadrilateral=False)["quadrilateral"]) == 0.0


def test_geometric_losses_need_all_maps():
    flows = {(1, 2): np.zeros((1, 8, 8, 2), np.float32)}
    with pytest.raises(KeyError):
        L.geometric_losses(flows, {(1, 2): np.ones((1, 8, 8, 1), np.float32)})


# ----------------------------------------------------------------------------- L_p

def test_photometric_loss_is_lowest_at_the_exact_maps(gap):
    images, flows, _ = _exact(scene_lib.two_plane_scene())
    masks = L.confidence_masks(flows)
    exact = float(L.photometric_loss(images, flows, masks))
    zero = float(L.photometric_loss(images, {p: 0 * f for p, f in flows.items()}, masks))
    shifted = float(L.photometric_loss(images, {p: f + 1.0 for p, f in flows.items()}, masks))
    assert exact < 0.5 * zero and exact < 0.5 * shifted
    # Sum over pairs of the single-pair census terms, each computed the TF1 way.
    terms = L.photometric_terms(images, flows, masks)
    assert len(terms) == 12
    for (i, j), value in terms.items():
        ref = L.census_loss(images[i], warp(images[j], flows[(i, j)]), masks[(i, j)])
        gap.allclose("a term vs census_loss of the pair", float(value), float(ref), 1e-5, 0.0, SAME)
    gap.allclose("L_p vs the sum of its terms", exact, sum(float(v) for v in terms.values()), 1e-5, 0.0, SAME)
    # [B,4,H,W,3] input gives the same value.
    stacked = np.stack([images[v] for v in (1, 2, 3, 4)], axis=1)
    gap.allclose("L_p of [B,4,H,W,3] vs of a dict", float(L.photometric_loss(stacked, flows, masks)), exact,
                 1e-6, 0.0, SAME)


@pytest.mark.parametrize("census_kernel,recompute", [("tf", False), ("xla", False), ("xla", True)])
def test_photometric_terms_warp_the_grey_levels_with_the_rgb_warps_gradient(rng, census_kernel, recompute,
                                                                           gap):
    """L_p warps the grey levels (the census reads nothing else); the TF1 way warps RGB and
    then takes the grey levels.  The warp is linear in the image, so value and flow gradient
    agree up to rounding, at sub-pixel flows and with matches out of the frame.  (The census
    sums 49 neighbour terms that nearly cancel, so a few small entries of the gradient differ
    by up to 0.5 % relative: compared in L2 and against the largest entry.)  The XLA-fused
    census (``[loss] census_kernel = xla``), recomputed or not, is held to the same bar."""
    images = {v: tf.constant(rng.random((2, 20, 28, 3), dtype=np.float32)) for v in (1, 2, 3, 4)}
    pairs = ((1, 2), (3, 1), (4, 2))
    flows = {p: tf.Variable(rng.normal(0, 3, (2, 20, 28, 2)).astype(np.float32)) for p in pairs}
    masks = {p: tf.constant((rng.random((2, 20, 28, 1)) > 0.2).astype(np.float32)) for p in pairs}
    with tf.GradientTape(persistent=True) as tape:
        got = tf.add_n(list(L.photometric_terms(images, flows, masks, recompute=recompute,
                                                census_kernel=census_kernel).values()))
        want = tf.add_n([L.census_loss(images[i], warp(images[j], flows[(i, j)]), masks[(i, j)])
                         for i, j in pairs])
    gap.allclose("L_p, grey warp vs RGB warp", float(got), float(want), 1e-5, 0.0, SAME)
    for p in pairs:
        g_got, g_want = tape.gradient(got, flows[p]).numpy(), tape.gradient(want, flows[p]).numpy()
        scale = np.abs(g_want).max()
        assert scale > 0
        gap.check("flow gradient, grey vs RGB warp, relative L2",
                  np.linalg.norm(g_got - g_want) / np.linalg.norm(g_want), 1e-4, SAME)
        gap.check("flow gradient, grey vs RGB warp, max / largest", np.abs(g_got - g_want).max() / scale,
                  2e-4, SAME)


def test_census_loss_ignores_brightness_and_contrast():
    """Census (Sec. 4.3: "robust for illumination change") vs the RGB psi loss.

    A brightness offset leaves the census loss unchanged (only differences of grey
    values enter, and the border mask hides the zero padding); a contrast change moves
    it by a few % of its range between the exact map and a 1-px-wrong map, several
    times less than the RGB loss, and the exact map stays the minimiser.
    """
    images, flows, _ = _exact(scene_lib.two_plane_scene())
    masks = L.confidence_masks(flows)
    i1, i2, w, m = images[1], images[2], flows[(1, 2)], masks[(1, 2)]

    def census(img, shift=0.0):
        return float(L.census_loss(i1, warp(img, w + shift), m))

    def rgb(img, shift=0.0):
        return float(L.robust_loss(i1 - warp(img, w + shift), m))

    brighter = i2 + 0.05
    assert brighter.max() <= 1
    np.testing.assert_allclose(census(brighter), census(i2), rtol=1e-4)
    assert abs(rgb(brighter) - rgb(i2)) > 0.1 * rgb(i2)

    shifts = (-1.0, -0.5, 0.0, 0.5, 1.0)
    for gain, offset in ((0.9, 0.05), (1.1, -0.03)):
        changed = np.clip(gain * i2 + offset, 0, 1)
        census_range = census(i2, 1.0) - census(i2)
        rgb_range = rgb(i2, 1.0) - rgb(i2)
        census_ratio = abs(census(changed) - census(i2)) / census_range
        rgb_ratio = abs(rgb(changed) - rgb(i2)) / rgb_range
        print(f"contrast {gain}: census moves {census_ratio:.3f} of its range, rgb {rgb_ratio:.3f}")
        assert census_ratio < 0.07 and rgb_ratio > 3 * census_ratio
        values = [census(changed, s) for s in shifts]
        assert int(np.argmin(values)) == shifts.index(0.0)


# ----------------------------------------------------------------------------- total, gradients

def test_teacher_loss_weights_and_skips(gap):
    images, flows, _ = _exact(scene_lib.smooth_scene())
    cfg = LossConfig()
    out = L.teacher_loss(images, flows, None, cfg)
    masks = L.confidence_masks(flows)
    lp = float(L.photometric_loss(images, flows, masks))
    geo = L.geometric_losses(flows, masks)
    gap.allclose(TERMS, float(out["photometric"]), lp, 1e-6, 0.0, SAME)
    gap.allclose(TERMS, float(out["quadrilateral"]), float(geo["quadrilateral"]), 1e-6, 0.0, SAME)
    gap.allclose(TERMS, float(out["total"]),
                 lp + 0.1 * float(geo["quadrilateral"]) + 0.2 * float(geo["triangle"]), 1e-6, 0.0, SAME)
    # use_occlusion = False: L_p unmasked, geometric terms still masked.
    no_occ = L.teacher_loss(images, flows, None, dataclasses.replace(cfg, use_occlusion=False))
    gap.allclose(TERMS, float(no_occ["photometric"]), float(L.photometric_loss(images, flows, None)),
                 1e-6, 0.0, SAME)
    gap.allclose(TERMS, float(no_occ["triangle"]), float(out["triangle"]), 1e-6, 0.0, SAME)
    # Weight 0 skips the computation: two maps only would make the geometric terms fail.
    two = {(1, 2): flows[(1, 2)], (2, 1): flows[(2, 1)]}
    only_p = L.teacher_loss(images, two, None,
                            dataclasses.replace(cfg, weight_quadrilateral=0.0, weight_triangle=0.0))
    assert float(only_p["quadrilateral"]) == 0.0 and float(only_p["triangle"]) == 0.0
    gap.allclose(TERMS, float(only_p["total"]), float(only_p["photometric"]), 1e-6, 0.0, SAME)
    abs_cfg = dataclasses.replace(cfg, photometric="abs_robust")
    gap.allclose(TERMS, float(L.teacher_loss(images, flows, masks, abs_cfg)["photometric"]),
                 float(L.photometric_loss(images, flows, masks, "abs_robust")), 1e-6, 0.0, SAME)


def test_gradients_of_the_total_loss_reach_every_flow_and_not_the_masks(rng, gap):
    images, flows, _ = _exact(scene_lib.smooth_scene())
    variables = {p: tf.Variable(f + rng.normal(0, 0.3, f.shape).astype(np.float32))
                 for p, f in flows.items()}
    with tf.GradientTape(persistent=True) as tape:
        out = L.teacher_loss(images, variables, None, LossConfig())
        geo_inside = L.geometric_losses(variables, L.confidence_masks(variables))
    grads = tape.gradient(out["total"], variables)
    for pair, g in grads.items():
        assert g is not None, pair
        g = g.numpy()
        assert np.all(np.isfinite(g)) and np.abs(g).max() > 0, pair
    # Masks computed inside the tape carry no gradient: same gradient as with constant masks.
    const_masks = {p: tf.constant(m) for p, m in L.confidence_masks(variables).items()}
    with tf.GradientTape() as tape2:
        geo_const = L.geometric_losses(variables, const_masks)
    g_inside = tape.gradient(geo_inside["triangle"], variables)
    g_const = tape2.gradient(geo_const["triangle"], variables)
    for p in variables:
        gap.check("L_t gradient, masks inside the tape vs constant, max",
                  np.abs(g_inside[p].numpy() - g_const[p].numpy()).max(), 1e-7, SAME)
    # Finite-difference check of one element of the triangle loss.
    pair, idx = (1, 2), (0, 10, 20, 0)
    base = variables[pair].numpy()
    h = 1e-2
    vals = []
    for sign in (1, -1):
        moved = dict(variables)
        arr = base.copy()
        arr[idx] += sign * h
        moved[pair] = tf.constant(arr)
        vals.append(float(L.geometric_losses(moved, const_masks)["triangle"]))
    numeric = (vals[0] - vals[1]) / (2 * h)
    np.testing.assert_allclose(g_const[pair].numpy()[idx], numeric, rtol=0.05, atol=1e-6)


# ----------------------------------------------------------------------------- L_s

def test_self_supervision_loss(rng):
    shape = (2, 6, 8, 2)
    teacher = {p: rng.normal(0, 2, shape).astype(np.float32) for p in ((1, 2), (2, 1), (1, 3))}
    student = {p: tf.Variable(t + rng.normal(0, 1, shape).astype(np.float32))
               for p, t in teacher.items()}
    masks = {p: (rng.uniform(size=shape[:3] + (1,)) > 0.4).astype(np.float32) for p in teacher}
    teacher_t = {p: tf.constant(t) for p, t in teacher.items()}
    with tf.GradientTape() as tape:
        tape.watch(list(teacher_t.values()))
        ls = self_supervision_loss(student, teacher_t, masks)
    ref = sum(robust_np(student[p].numpy() - teacher[p], masks[p]) for p in teacher)
    np.testing.assert_allclose(float(ls), ref, rtol=1e-5)
    grads = tape.gradient(ls, list(student.values()) + list(teacher_t.values()))
    assert all(g is not None for g in grads[:3]) and all(g is None for g in grads[3:])
    with pytest.raises(KeyError):
        self_supervision_loss({}, teacher_t, masks)


# ----------------------------------------------------------------------------- synthetic world

_WORLD_VIEWS = {1: (0, 0), 2: (1, 0), 3: (0, 1), 4: (1, 1)}  # (camera, frame offset), I1..I4


@pytest.fixture(scope="module")
def world_sample():
    synthetic = pytest.importorskip("flow2stereo_tf.data.synthetic")
    from flow2stereo_tf.data.synthetic.render import correspondence_at, pixel_grid
    h, w = 48, 96
    scene = synthetic.make_scene(synthetic.scene_rng(0, 0), (h, w), synthetic.world_options("easy"))
    npz = synthetic.sample_correspondences(scene, 0)  # the content of correspondences/*.npz
    flows = {(i, j): npz[f"flow_{i}_{j}"][None].astype(np.float32) for (i, j) in scene_lib.PAIRS}
    valid = {(i, j): npz[f"valid_{i}_{j}"][None, ..., None].astype(np.float32)
             for (i, j) in scene_lib.PAIRS}
    images = {v: npz[f"image_{v}"][None].astype(np.float32) / 255.0 for v in (1, 2, 3, 4)}
    # Where bilinear sampling of w_b->d at p + w_a->b is exact (to 2e-5 px), by the world's own
    # sub-pixel ray casting: elsewhere (depth edges, perspective curvature) the interpolation,
    # not the loss, leaves a residual.
    exact_sampling = {}
    xy = pixel_grid(h, w)
    for a, b, c, d in CORNERS_BY_HAND:
        for mid, first in ((b, (a, b)), (c, (a, c))):
            at = xy + flows[first][0].reshape(-1, 2).astype(np.float64)
            truth = correspondence_at(scene, _WORLD_VIEWS[mid], _WORLD_VIEWS[d], at).flow
            sampled = warp_np(flows[(mid, d)], flows[first])[0].reshape(-1, 2)
            ok = np.abs(sampled - truth).max(-1) < 2e-5
            exact_sampling[first] = ok.reshape(1, h, w, 1).astype(np.float32)
    return images, flows, valid, exact_sampling


def test_synthetic_world_maps_sit_at_floor(world_sample, rng):
    images, flows, valid, exact_sampling = world_sample
    conf = L.confidence_masks(flows)
    masks = {p: conf[p].numpy() * valid[p] * exact_sampling.get(p, 1.0) for p in flows}
    out = L.geometric_losses(flows, masks)
    print(f"synthetic world: L_q - floor {float(out['quadrilateral']) - L.QUADRILATERAL_FLOOR:.2e}, "
          f"L_t - floor {float(out['triangle']) - L.TRIANGLE_FLOOR:.2e}")
    assert abs(float(out["quadrilateral"]) - L.QUADRILATERAL_FLOOR) < 1e-3
    assert abs(float(out["triangle"]) - L.TRIANGLE_FLOOR) < 1e-3
    # With the plain confidence x visibility masks the interpolation residual is still small.
    plain = L.geometric_losses(flows, {p: conf[p].numpy() * valid[p] for p in flows})
    print(f"  plain masks: L_q - floor {float(plain['quadrilateral']) - L.QUADRILATERAL_FLOOR:.3f},"
          f" L_t - floor {float(plain['triangle']) - L.TRIANGLE_FLOOR:.3f}")
    assert float(plain["quadrilateral"]) - L.QUADRILATERAL_FLOOR < 0.05
    # A perturbed map leaves the floor.
    bumped = dict(flows)
    bumped[(2, 4)] = flows[(2, 4)] + _bump(flows[(2, 4)].shape, 0.5, rng)
    out = L.geometric_losses(bumped, masks)
    assert float(out["quadrilateral"]) > L.QUADRILATERAL_FLOOR + 0.1
    assert float(out["triangle"]) > L.TRIANGLE_FLOOR + 0.1
    # Disparity sign convention on the world: d = -u_1->2 > 0 at visible pixels, v_1->2 = 0.
    from flow2stereo_tf.views import disparity_from_flow
    d = disparity_from_flow(flows[(1, 2)]).numpy()
    assert np.all(d[valid[(1, 2)] > 0] > 0) and np.abs(flows[(1, 2)][..., 1]).max() < 1e-5


def test_synthetic_world_confidence_and_photometric(world_sample):
    images, flows, valid, _ = world_sample
    conf = L.confidence_masks(flows)
    pred = np.concatenate([1 - conf[p].numpy().ravel() for p in flows]) > 0.5
    gt = np.concatenate([1 - valid[p].ravel() for p in flows]) > 0.5
    tp = np.sum(pred & gt)
    precision, recall = tp / pred.sum(), tp / gt.sum()
    print(f"synthetic world fb check vs exact occlusion: occluded {gt.mean():.3f}, "
          f"precision {precision:.3f}, recall {recall:.3f}")
    assert precision > 0.8 and recall > 0.6
    exact = float(L.photometric_loss(images, flows, conf))
    zero = float(L.photometric_loss(images, {p: 0 * f for p, f in flows.items()}, conf))
    assert exact < 0.8 * zero


@pytest.mark.parametrize("make", [scene_lib.smooth_scene, scene_lib.two_plane_scene])
def test_mean_reduction_averages_the_corners_and_decompositions(make, rng, gap):
    """``geometric_reduction = mean``: exact maps give psi(0) per family (not 4 or 8 psi(0)),
    and a perturbed map's L_q / L_t are the sum-reduced values over 4 and 8."""
    _, flows, visible = _exact(make())
    masks = _exact_masks(flows, visible)
    mean = L.geometric_losses(flows, masks, reduction="mean")
    assert abs(float(mean["quadrilateral"]) - PSI0) < 1e-4
    assert abs(float(mean["triangle"]) - PSI0) < 1e-4
    perturbed = dict(flows)
    perturbed[(1, 2)] = flows[(1, 2)] + _bump(flows[(1, 2)].shape, 0.7, rng)
    total = L.geometric_losses(perturbed, masks)
    mean = L.geometric_losses(perturbed, masks, reduction="mean")
    gap.allclose("mean vs sum / 4", float(mean["quadrilateral"]), float(total["quadrilateral"]) / 4,
                 1e-6, 0.0, MASKS_HELD)
    gap.allclose("mean vs sum / 8", float(mean["triangle"]), float(total["triangle"]) / 8, 1e-6, 0.0, MASKS_HELD)
    with pytest.raises(ValueError, match="reduction"):
        L.geometric_losses(flows, masks, reduction="max")


def test_teacher_loss_reads_the_geometric_reduction_from_the_config():
    images, flows, visible = _exact(scene_lib.two_plane_scene())
    masks = _exact_masks(flows, visible)
    cfg = LossConfig()
    total_sum = float(L.teacher_loss(images, flows, masks, cfg)["total"])
    total_mean = float(L.teacher_loss(images, flows, masks,
                                      dataclasses.replace(cfg, geometric_reduction="mean"))["total"])
    # exact maps: L_q = 4 psi(0) (sum) or psi(0) (mean), L_t = 8 psi(0) or psi(0)
    expected_gap = cfg.weight_quadrilateral * 3 * PSI0 + cfg.weight_triangle * 7 * PSI0
    assert abs((total_sum - total_mean) - expected_gap) < 1e-3


def test_in_frame_masks_match_a_pixel_loop(rng):
    flow = rng.uniform(-3, 3, (2, 5, 7, 2)).astype(np.float32)
    flow[0, 0, 0] = [0.0, 0.0]      # the corner itself: inside
    flow[0, 4, 6] = [0.0, 0.01]     # just below the last row: outside
    flow[1, 2, 3] = [3.0, -2.0]     # lands on (6, 0), the last column: inside
    got = L.in_frame_masks({(1, 2): flow})[(1, 2)].numpy()
    expected = np.zeros((2, 5, 7, 1), np.float32)
    for b in range(2):
        for y in range(5):
            for x in range(7):
                u, v = flow[b, y, x]
                expected[b, y, x, 0] = float(0 <= x + u <= 6 and 0 <= y + v <= 4)
    np.testing.assert_array_equal(got, expected)
    assert got[0, 0, 0, 0] == 1 and got[0, 4, 6, 0] == 0 and got[1, 2, 3, 0] == 1


def test_teacher_loss_with_in_frame_geometric_masks(rng, gap):
    """``geometric_masks = in_frame``: L_q / L_t under the in-frame maps (numpy reference), L_p
    still under the confidence maps passed in."""
    images, flows, visible = _exact(scene_lib.moving_depth_scene())
    noisy = {p: f + rng.normal(0, 0.8, f.shape).astype(np.float32) for p, f in flows.items()}
    conf = _exact_masks(flows, visible)
    h, w = next(iter(noisy.values())).shape[1:3]
    yy, xx = np.mgrid[0:h, 0:w]
    in_frame = {p: ((xx + f[0, ..., 0] >= 0) & (xx + f[0, ..., 0] <= w - 1) & (yy + f[0, ..., 1] >= 0)
                    & (yy + f[0, ..., 1] <= h - 1))[None, ..., None].astype(np.float32)
                for p, f in noisy.items()}
    assert 0.7 < np.mean([m.mean() for m in in_frame.values()]) < 1.0  # some leave the frame
    cfg = dataclasses.replace(LossConfig(), geometric_masks="in_frame")
    out = L.teacher_loss(images, noisy, conf, cfg)
    lq, lt = geometric_np(noisy, in_frame)
    np.testing.assert_allclose(float(out["quadrilateral"]), lq, rtol=2e-5)
    np.testing.assert_allclose(float(out["triangle"]), lt, rtol=2e-5)
    confident = L.teacher_loss(images, noisy, conf, LossConfig())
    gap.allclose("L_p, in_frame vs confident config", float(out["photometric"]),
                 float(confident["photometric"]), 1e-6, 0.0, SAME)
    lq_conf, _ = geometric_np(noisy, conf)
    np.testing.assert_allclose(float(confident["quadrilateral"]), lq_conf, rtol=2e-5)
    assert abs(lq - lq_conf) > 1e-3  # the two mask choices are different losses here
