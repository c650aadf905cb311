"""Views, pairs, the disparity sign convention and the batched 12-pair forward pass."""
import numpy as np
import pytest
import tensorflow as tf

from flow2stereo_tf import views
from flow2stereo_tf.errors import ShapeError
from flow2stereo_tf.networks import all_pairs as AP

import analytic_scene as scene_lib
from numpy_reference import warp_np


def test_pairs_and_kinds():
    assert len(views.PAIRS) == 12 and len(set(views.PAIRS)) == 12
    assert views.PAIRS[:3] == ((1, 2), (1, 3), (1, 4))
    assert all(i != j and i in views.VIEWS and j in views.VIEWS for i, j in views.PAIRS)
    groups = views.STEREO_PAIRS + views.FLOW_PAIRS + views.CROSS_PAIRS
    assert sorted(groups) == sorted(views.PAIRS)
    assert {views.pair_kind(p) for p in views.STEREO_PAIRS} == {"stereo"}
    assert {views.pair_kind(p) for p in views.FLOW_PAIRS} == {"flow"}
    assert {views.pair_kind(p) for p in views.CROSS_PAIRS} == {"cross"}
    with pytest.raises(ValueError):
        views.pair_kind((1, 1))
    # Stereo = same time, flow = same camera (views 1, 3 left; 1, 2 at t).
    camera = {1: "L", 2: "R", 3: "L", 4: "R"}
    time = {1: 0, 2: 0, 3: 1, 4: 1}
    for i, j in views.PAIRS:
        kind = views.pair_kind((i, j))
        assert (time[i] == time[j]) == (kind == "stereo")
        assert (camera[i] == camera[j]) == (kind == "flow")


def test_square_corners_relabel_the_views():
    assert views.SQUARE_CORNERS == ((1, 2, 3, 4), (2, 1, 4, 3), (3, 4, 1, 2), (4, 3, 2, 1))
    for a, b, c, d in views.SQUARE_CORNERS:
        assert views.pair_kind((a, b)) == "stereo" and views.pair_kind((c, d)) == "stereo"
        assert views.pair_kind((a, c)) == "flow" and views.pair_kind((b, d)) == "flow"
        assert views.pair_kind((a, d)) == "cross"
        assert (b, c, d) == (views.stereo_partner(a), views.temporal_partner(a), views.opposite(a))
    # The four diagonals of the corners are exactly the cross maps.
    assert sorted((a, d) for a, _, _, d in views.SQUARE_CORNERS) == sorted(views.CROSS_PAIRS)


def test_disparity_sign_and_eq9_on_the_analytic_scene():
    scene = scene_lib.smooth_scene()
    flows, visible = scene_lib.correspondences(scene)
    f = scene_lib.batch(flows)
    d_t = views.disparity_from_flow(f[(1, 2)]).numpy()
    assert d_t.shape == (1, scene.height, scene.width, 1)
    # d = f' B / Z >= 0, here 40 * 0.25 / 4 = 2.5 px everywhere; the map has v = 0.
    np.testing.assert_allclose(d_t, 2.5, atol=1e-5)
    assert np.abs(f[(1, 2)][..., 1]).max() < 1e-6
    np.testing.assert_allclose(views.flow_from_disparity(d_t).numpy(), f[(1, 2)], atol=1e-6)
    # Eq. 9: u_r - u_l = (-d_t+1) - (-d_t), read at corresponding pixels.
    z_t1 = 4.0 - scene.camera_motion[2]
    d_t1_expected = scene.focal * scene.baseline / z_t1
    d_t1 = warp_np(views.disparity_from_flow(f[(3, 4)]).numpy(), f[(1, 3)])  # d_t+1 at p_t+1^l
    u_l = f[(1, 3)][..., 0:1]
    u_r = warp_np(f[(2, 4)][..., 0:1], f[(1, 2)])  # u_2->4 at p_t^r
    ok = (visible[(1, 3)] & visible[(1, 2)])[None, ..., None]
    np.testing.assert_allclose(d_t1[ok], d_t1_expected, atol=1e-4)
    np.testing.assert_allclose((u_r - u_l)[ok], (-d_t1 + d_t)[ok], atol=1e-4)
    assert abs(d_t1_expected - 2.5) > 0.2  # the scene really changes depth


def test_disparity_is_the_clamped_minus_u_for_numpy_and_tensors():
    """d = max(-u, 0) (KITTI: d >= 0), [..., 2] -> [..., 1], from numpy or tensors."""
    u = np.array([[-3.5, 0.0, 2.0, -0.25]], np.float32)
    flow = np.stack([u, np.ones_like(u)], -1)  # [1, 4, 2]
    expected = np.array([[3.5, 0.0, 0.0, 0.25]], np.float32)[..., None]
    d = views.disparity_from_flow(flow).numpy()
    assert d.dtype == np.float32
    np.testing.assert_array_equal(d, expected)
    t = views.disparity_from_flow(tf.constant(flow[None]))
    assert t.shape == (1, 1, 4, 1)
    np.testing.assert_array_equal(t.numpy()[0], expected)
    with pytest.raises(ShapeError):
        views.disparity_from_flow(np.zeros((4, 4, 3), np.float32))


def test_as_views_forms_and_errors(rng):
    imgs = rng.uniform(size=(2, 4, 8, 8, 3)).astype(np.float32)
    from_tensor = views.as_views(imgs)
    from_list = views.as_views([imgs[:, k] for k in range(4)])
    from_dict = views.as_views({v: imgs[:, v - 1] for v in views.VIEWS})
    for v in views.VIEWS:
        np.testing.assert_array_equal(from_tensor[v].numpy(), imgs[:, v - 1])
        np.testing.assert_array_equal(from_list[v].numpy(), imgs[:, v - 1])
        np.testing.assert_array_equal(from_dict[v].numpy(), imgs[:, v - 1])
    with pytest.raises(ShapeError):
        views.as_views(imgs[:, :3])
    with pytest.raises(ShapeError):
        views.as_views({1: imgs[:, 0], 2: imgs[:, 1], 3: imgs[:, 2]})
    with pytest.raises(ShapeError):
        views.as_views([imgs[:, 0], imgs[:, 1], imgs[:, 2], imgs[:1, 3]])
    with pytest.raises(ShapeError):
        views.disparity_from_flow(tf.zeros((1, 4, 4, 3)))


class _CountingToyModel:
    """pyramid / estimate with a known answer: pair (i, j) -> (I_i - I_j)[..., :2]."""

    def __init__(self):
        self.pyramid_batches = []
        self.estimate_batches = []

    def pyramid(self, images):
        self.pyramid_batches.append(images.shape[0])
        return {2: images, 3: images[:, ::2, ::2]}

    def estimate(self, f1, f2, image_size):
        self.estimate_batches.append(f1[2].shape[0])
        if isinstance(image_size[0], int):  # static shapes: the real image size is passed
            assert tuple(image_size) == tuple(f1[2].shape[1:3])
        return {"full_res": (f1[2] - f2[2])[..., :2], "level_3": (f1[3] + 2 * f2[3])[..., :2]}


def test_forward_all_pairs_gathers_the_right_features(rng):
    b = 3
    imgs = rng.uniform(size=(b, 4, 6, 8, 3)).astype(np.float32)
    model = _CountingToyModel()
    out = AP.forward_all_pairs(model, imgs)
    assert model.pyramid_batches == [4 * b] and model.estimate_batches == [12 * b]
    assert set(out) == set(views.PAIRS)
    for i, j in views.PAIRS:
        np.testing.assert_allclose(out[(i, j)]["full_res"].numpy(),
                                   (imgs[:, i - 1] - imgs[:, j - 1])[..., :2], atol=1e-7)
        np.testing.assert_allclose(out[(i, j)]["level_3"].numpy(),
                                   (imgs[:, i - 1, ::2, ::2] + 2 * imgs[:, j - 1, ::2, ::2])[..., :2],
                                   atol=1e-6)
    sub = AP.forward_all_pairs(model, imgs, pairs=[(3, 1), (2, 4)])
    assert list(sub) == [(3, 1), (2, 4)] and model.estimate_batches[-1] == 2 * b
    assert set(AP.flows_of(out)) == set(views.PAIRS)


@pytest.fixture(scope="module")
def pwc_model(draw):
    model_lib = pytest.importorskip("flow2stereo_tf.networks.pwc_net")
    tf.random.set_seed(7 + draw)
    return model_lib.PWCFlow()


def test_batched_and_separate_forward_agree_on_pwcflow(pwc_model, rng, gap):
    imgs = rng.uniform(size=(1, 4, 64, 64, 3)).astype(np.float32)
    batched = AP.forward_all_pairs(pwc_model, imgs)
    separate = AP.forward_pairs_separately(pwc_model, imgs)
    diffs = {}
    for pair in views.PAIRS:
        assert set(batched[pair]) == set(separate[pair])
        for key, value in batched[pair].items():
            assert value.shape == separate[pair][key].shape
            diffs.setdefault(key, []).append(
                np.abs(value.numpy() - separate[pair][key].numpy()).ravel())
    for key, parts in sorted(diffs.items()):
        d = np.concatenate(parts)
        print(f"batched vs separate {key}: max {d.max():.2e}, p99.9 {np.percentile(d, 99.9):.2e},"
              f" median {np.median(d):.2e} px")
        # Same flows within 1e-4 px at levels 6-3.  At level 2 and above the batch size
        # changes the conv kernels' rounding, and a random-init PWC-Net amplifies ulp-level
        # differences (l2_normalize of warp samples that fall outside the image, MANIFEST
        # "Expected numerical spread": the original's own reruns move full_res by up to
        # 1.8e-2 px).  Measured over seeds: max 2e-5 .. 9e-4 px, median <= 1.5e-5 px.  So
        # the fine levels get 1e-4 px on the median, 1e-3 on the 99th percentile and the
        # original's spread on the max; a gather/split bug moves every pixel by >= 1e-2 px.
        if key in ("level_6", "level_5", "level_4", "level_3"):
            gap.check("levels 6-3, max px", d.max(), 1e-4, COARSE_FLIPS)
        else:
            gap.check("levels 2-0, median px", np.median(d), 1e-4, FINE_FLIPS)
            gap.check("levels 2-0, 99th percentile px", np.percentile(d, 99), 1e-3, FINE_FLIPS)
            gap.check("levels 2-0, max px", d.max(), 2e-2, FINE_FLIPS)
    # The pairs really differ (a gather bug that returned one pair 12 times would pass above
    # only if the separate path had the same bug).
    assert np.abs(batched[(1, 2)]["full_res"].numpy() - batched[(2, 1)]["full_res"].numpy()).max() > 1e-3


COARSE_FLIPS = "the warp's border rule (a sample past the last row reads 0), rarely at coarse levels"
FINE_FLIPS = "the warp's border rule flips samples: the max takes the original's own spread"


def test_forward_all_pairs_in_tf_function_with_unknown_sizes(rng):
    imgs = rng.uniform(size=(2, 4, 6, 8, 3)).astype(np.float32)
    model = _CountingToyModel()
    eager = AP.forward_all_pairs(model, imgs)

    @tf.function(input_signature=[tf.TensorSpec([None, 4, None, None, 3], tf.float32)])
    def run(x):
        return {f"{i}{j}": v["full_res"] for (i, j), v in AP.forward_all_pairs(model, x).items()}

    graph = run(tf.constant(imgs))
    for (i, j) in views.PAIRS:
        np.testing.assert_allclose(graph[f"{i}{j}"].numpy(), eager[(i, j)]["full_res"].numpy(),
                                   atol=1e-7)
