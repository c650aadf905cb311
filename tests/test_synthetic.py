"""The synthetic world: exact geometry against independent references (analytic planes, a
brute-force ray caster written here, the paper's Eq. 5/9/10/11), photometric consistency,
the KITTI files, determinism, the CLI and the statistics tool."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from flow2stereo_tf.data import synthetic as S
from flow2stereo_tf.errors import ConfigError

from numpy_reference import bilinear_np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


# --------------------------------------------------------------------------- references
def yaw(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def cam_center(scene, cam, t):
    return scene.ego_center[t] + scene.ego_rot[t][:, 0] * cam * scene.camera.baseline


def brute_trace(scene, cam, t, xy):
    """Every face in world coordinates, every ray, no culling: depth [N], face [N]."""
    c = scene.camera
    cx, cy = (c.width - 1) / 2.0, (c.height - 1) / 2.0
    rc, center = scene.ego_rot[t], cam_center(scene, cam, t)
    d = np.stack([(xy[:, 0] - cx) / c.focal, (xy[:, 1] - cy) / c.focal, np.ones(len(xy))], 1) @ rc.T
    best, best_f = np.full(len(xy), np.inf), np.full(len(xy), -1)
    fc = scene.faces
    for f in range(len(fc)):
        k = fc.obj[f]
        r = yaw(scene.obj_yaw0[k] + scene.obj_yaw_rate[k] * t)
        tr = scene.obj_p0[k] + scene.obj_velocity[k] * t
        o, a1, a2 = r @ fc.origin[f] + tr, r @ fc.axis1[f], r @ fc.axis2[f]
        n = np.cross(a1, a2)
        with np.errstate(divide="ignore", invalid="ignore"):
            s = ((o - center) @ n) / (d @ n)
            p = center + s[:, None] * d - o
            ok = (s > 0) & (np.abs(p @ a1) <= fc.half[f, 0]) & (np.abs(p @ a2) <= fc.half[f, 1])
        ok &= s < best
        best[ok], best_f[ok] = s[ok], f
    return best, best_f


def brute_correspondence(scene, src, dst):
    """Reference w_{src->dst} on the pixel grid: hit, move rigidly, project, z-test by casting."""
    c = scene.camera
    y, x = np.mgrid[0:c.height, 0:c.width].astype(float)
    xy = np.stack([x.ravel(), y.ravel()], 1)
    depth, face = brute_trace(scene, *src, xy)
    rc, center = scene.ego_rot[src[1]], cam_center(scene, *src)
    d = np.stack([(xy[:, 0] - c.cx) / c.focal, (xy[:, 1] - c.cy) / c.focal, np.ones(len(xy))], 1) @ rc.T
    pts = center + depth[:, None] * d
    obj = scene.faces.obj[face]
    for k in np.unique(obj[obj > 0]):
        m = obj == k
        r0 = yaw(scene.obj_yaw0[k] + scene.obj_yaw_rate[k] * src[1])
        r1 = yaw(scene.obj_yaw0[k] + scene.obj_yaw_rate[k] * dst[1])
        p0 = scene.obj_p0[k] + scene.obj_velocity[k] * src[1]
        p1 = scene.obj_p0[k] + scene.obj_velocity[k] * dst[1]
        pts[m] = (r1 @ (r0.T @ (pts[m] - p0).T)).T + p1
    cam_pts = (pts - cam_center(scene, *dst)) @ scene.ego_rot[dst[1]]
    z = cam_pts[:, 2]
    q = np.stack([c.focal * cam_pts[:, 0] / z + c.cx, c.focal * cam_pts[:, 1] / z + c.cy], 1)
    inside = (z > 0) & (q[:, 0] >= 0) & (q[:, 0] <= c.width - 1) & (q[:, 1] >= 0) & (q[:, 1] <= c.height - 1)
    valid = np.zeros(len(xy), bool)
    zb, fb = brute_trace(scene, *dst, q[inside])
    valid[inside] = (fb == face[inside]) & (np.abs(zb - z[inside]) < 1e-6 * z[inside])
    return (q - xy).reshape(c.height, c.width, 2), valid.reshape(c.height, c.width)


def grid(h, w):
    y, x = np.mgrid[0:h, 0:w].astype(float)
    return np.stack([x.ravel(), y.ravel()], 1)


# --------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def scene():
    """A medium (occluding movers, yaw) scene, photometrically clean for the warp test."""
    opts = S.world_options("medium", noise=0.0, stereo_gain=0.0, stereo_bias=0.0)
    sc = S.make_scene(np.random.default_rng(5), (48, 112), opts)
    return sc


@pytest.fixture(scope="module")
def sample(scene):
    return S.sample_correspondences(scene, 0)


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    root = str(tmp_path_factory.mktemp("synth"))
    info = S.render_world(root, scenes=2, size=(32, 64), seed=3, difficulty="easy")
    return root, info


# --------------------------------------------------------------------------- geometry
def test_ground_and_wall_depth_analytic():
    opts = S.world_options("easy", objects=(0, 0), facades=0.0)
    sc = S.make_scene(np.random.default_rng(0), (40, 80), opts)
    v = S.render_view(sc, 0, 0)  # frame 0: the left camera is the world frame
    c, h = sc.camera, opts.camera_height
    wall = sc.faces.origin[1, 2]
    rows = np.arange(c.height) - (c.height - 1) / 2.0  # principal point at the image centre
    with np.errstate(divide="ignore"):
        z_ground = np.where(rows > 0, c.focal * h / rows, np.inf)
    expect = np.minimum(z_ground, wall)[:, None].repeat(c.width, 1)
    np.testing.assert_allclose(v.depth, expect, rtol=1e-12)
    on_ground = z_ground[:, None].repeat(c.width, 1) < wall
    np.testing.assert_allclose(v.points[on_ground][:, 1], h, atol=1e-9)
    assert np.all(v.object_id == 0)


def test_ray_casting_matches_brute_force(scene):
    for cam, t in ((0, 10), (1, 3), (0, 20)):
        v = S.render_view(scene, cam, t)
        depth, face = brute_trace(scene, cam, t, grid(*v.depth.shape))
        assert np.mean(face.reshape(v.face_id.shape) == v.face_id) > 0.999
        same = face.reshape(v.face_id.shape) == v.face_id
        np.testing.assert_allclose(v.depth[same], depth.reshape(v.depth.shape)[same], rtol=1e-9)
    assert len(np.unique(v.object_id)) >= 3, "the test scene should show several objects"


@pytest.mark.parametrize("src,dst", [((0, 10), (0, 11)), ((0, 10), (1, 10)), ((1, 4), (0, 5)),
                                     ((1, 12), (1, 11))])
def test_correspondence_matches_brute_force(scene, src, dst):
    flow, valid = S.correspondence(scene, src, dst)
    ref_flow, ref_valid = brute_correspondence(scene, src, dst)
    assert np.mean(valid == ref_valid) > 0.998
    assert 0.3 < valid.mean() < 0.995  # some pixels are occluded or leave the image, most match
    np.testing.assert_allclose(flow[valid & ref_valid], ref_flow[valid & ref_valid], atol=1e-7)


def test_stereo_maps_are_horizontal_and_equal_disparity(scene, sample):
    c = scene.camera
    depth = S.render_view(scene, 0, 0).depth
    w12, w21 = sample["flow_1_2"], sample["flow_2_1"]
    assert np.max(np.abs(w12[..., 1])) < 1e-5 and np.max(np.abs(w21[..., 1])) < 1e-5
    np.testing.assert_allclose(w12[..., 0], -c.focal * c.baseline / depth, rtol=1e-5, atol=1e-5)
    assert np.all(w12[..., 0] <= 0) and np.all(w21[..., 0] >= 0)
    assert np.all(sample["flow_3_4"][..., 0] <= 0)


def _all_visible_pixels(sample, scene):
    """Pixels of I1 whose point is visible in I2, I3 and I4 (all correspondences defined)."""
    m = sample["valid_1_2"] & sample["valid_1_3"] & sample["valid_1_4"]
    ys, xs = np.nonzero(m)
    return np.stack([xs, ys], 1).astype(float), m


def test_quadrilateral_constraint_eq9(scene, sample):
    """u_r - u_l = d_t - d_{t+1} and v_r = v_l, second maps evaluated at the exact locations."""
    p, m = _all_visible_pixels(sample, scene)
    w12, w13 = sample["flow_1_2"][m].astype(float), sample["flow_1_3"][m].astype(float)
    c24 = S.correspondence_at(scene, (1, 0), (1, 1), p + w12)   # w_r at p + w_{1->2}(p)
    c34 = S.correspondence_at(scene, (0, 1), (1, 1), p + w13)   # d_{t+1} at p + w_{1->3}(p)
    assert c24.valid.all() and c34.valid.all()
    d_t, d_t1 = -w12[:, 0], -c34.flow[:, 0]
    np.testing.assert_allclose(c24.flow[:, 0] - w13[:, 0], d_t - d_t1, atol=1e-3)
    np.testing.assert_allclose(c24.flow[:, 1], w13[:, 1], atol=1e-3)
    assert len(p) > 500 and np.abs(d_t - d_t1).max() > 0.5  # disparity really changes


def test_triangle_and_quadrilateral_identities(scene, sample):
    """w14(p) = w12(p) + w24(p + w12(p)) = w13(p) + w34(p + w13(p)) (Eq. 10-11)."""
    p, m = _all_visible_pixels(sample, scene)
    w12, w13, w14 = (sample[k][m].astype(float) for k in ("flow_1_2", "flow_1_3", "flow_1_4"))
    w24 = S.correspondence_at(scene, (1, 0), (1, 1), p + w12).flow
    w34 = S.correspondence_at(scene, (0, 1), (1, 1), p + w13).flow
    np.testing.assert_allclose(w12 + w24, w14, atol=1e-3)
    np.testing.assert_allclose(w13 + w34, w14, atol=1e-3)
    # The stored maps, sampled bilinearly, agree closely away from surface boundaries.
    face2 = S.render_view(scene, 1, 0).face_id
    q = p + w12
    x0, y0 = np.floor(q[:, 0]).astype(int), np.floor(q[:, 1]).astype(int)
    x1, y1 = np.minimum(x0 + 1, face2.shape[1] - 1), np.minimum(y0 + 1, face2.shape[0] - 1)
    f = face2[y0, x0]
    interior = (face2[y0, x1] == f) & (face2[y1, x0] == f) & (face2[y1, x1] == f) \
        & sample["valid_2_4"][y0, x0] & sample["valid_2_4"][y1, x1]
    err = np.linalg.norm(w12 + bilinear_np(sample["flow_2_4"], q) - w14, axis=1)[interior]
    assert interior.sum() > 300 and np.median(err) < 0.01 and np.percentile(err, 95) < 0.1


def test_round_trip_correspondences_cancel(scene, sample):
    p, m = _all_visible_pixels(sample, scene)
    w14 = sample["flow_1_4"][m].astype(float)
    back = S.correspondence_at(scene, (1, 1), (0, 0), p + w14)
    assert back.valid.all()
    np.testing.assert_allclose(w14 + back.flow, 0.0, atol=1e-3)


def test_displacements_are_large_and_occlusions_exist(scene, sample):
    mag = np.linalg.norm(sample["flow_1_4"], axis=-1)
    assert mag.max() > 10  # tens of pixels at the default size (this one is 3.4x smaller)
    assert (~sample["valid_1_3"]).mean() > 0.02


# --------------------------------------------------------------------------- photometry
def warp_backward(img, flow):
    h, w = flow.shape[:2]
    return bilinear_np(img, grid(h, w) + flow.reshape(-1, 2)).reshape(img.shape)


def test_warping_right_image_reproduces_left(scene, sample):
    i1, i2 = sample["image_1"].astype(float), sample["image_2"]
    warped = warp_backward(i2, sample["flow_1_2"].astype(float))
    m = sample["valid_1_2"]
    err = np.abs(warped - i1)[m].mean()
    shuffled = np.abs(warp_backward(i2, np.zeros_like(sample["flow_1_2"])) - i1)[m].mean()
    assert err < 2.0, err  # < 2/255 on visible pixels
    assert shuffled > 4 * err  # the images are textured: without the flow the error is large
    # Temporal too: I3 warped to I1.
    warped = warp_backward(sample["image_3"], sample["flow_1_3"].astype(float))
    assert np.abs(warped - i1)[sample["valid_1_3"]].mean() < 3.0


def test_stereo_gain_difference():
    opts = S.world_options("medium", noise=0.0, stereo_gain=0.3, stereo_bias=0.0)
    sc = S.make_scene(np.random.default_rng(2), (32, 64), opts)
    left, right = S.render_view(sc, 0, 0).image, S.render_view(sc, 1, 0).image
    flow, valid = S.correspondence(sc, (0, 0), (1, 0))
    warped = warp_backward(right, flow)
    ratio = warped[valid].mean(axis=0) / left[valid].mean(axis=0)
    np.testing.assert_allclose(ratio, sc.gain[1], rtol=0.05)
    assert np.abs(sc.gain[1] - 1).max() > 0.01


# --------------------------------------------------------------------------- files
def test_layout_and_kitti_files_equal_ground_truth(world):
    from flow2stereo_tf.data.io import read_disp_png, read_flow_png, read_image
    root, info = world
    mv = os.path.join(root, "data_scene_flow_multiview", "training")
    tr = os.path.join(root, "data_scene_flow", "training")
    assert sorted(os.listdir(os.path.join(mv, "image_2"))) == \
        [f"{s:06d}_{t:02d}.png" for s in range(2) for t in range(21)]
    assert sorted(os.listdir(os.path.join(tr, "image_3"))) == \
        ["000000_10.png", "000000_11.png", "000001_10.png", "000001_11.png"]
    opts = S.world_options("easy")
    sc = S.make_scene(S.scene_rng(3, 1), (32, 64), opts)
    gt = S.benchmark_ground_truth(sc)
    f = "000001_10.png"
    for sub, key in (("flow_occ", "flow_occ"), ("flow_noc", "flow_noc")):
        flow, valid = read_flow_png(os.path.join(tr, sub, f))
        np.testing.assert_array_equal(valid, gt[key])
        assert np.abs(flow - gt["flow"])[valid].max() <= 1 / 128 + 1e-4  # float32 codes
    for sub, d, key in (("disp_occ_0", "disp0", "disp0_occ"), ("disp_noc_0", "disp0", "disp0_noc"),
                        ("disp_occ_1", "disp1", "disp1_occ"), ("disp_noc_1", "disp1", "disp1_noc")):
        disp, valid = read_disp_png(os.path.join(tr, sub, f))
        np.testing.assert_array_equal(valid, gt[key])
        assert np.abs(disp - gt[d])[valid].max() <= 1 / 512 + 1e-6
    assert gt["flow_noc"].mean() < gt["flow_occ"].mean()
    obj = read_image(os.path.join(tr, "obj_map", f))[..., 0]
    np.testing.assert_array_equal(obj, gt["obj_map"])
    left10 = read_image(os.path.join(mv, "image_2", "000001_10.png"))
    np.testing.assert_array_equal(left10, S.render_view(sc, 0, 10).image)
    np.testing.assert_array_equal(left10, read_image(os.path.join(tr, "image_2", f)))
    # disparity of frame 11 mapped to frame 10 = x_left11 - x_right11 of the same point
    w_l = S.correspondence(sc, (0, 10), (0, 11))[0]
    w_r = S.correspondence(sc, (0, 10), (1, 11))[0]
    m = gt["disp1_noc"]
    np.testing.assert_allclose(gt["disp1"][m], (w_l - w_r)[..., 0][m], atol=1e-6)
    with open(os.path.join(root, "world.json")) as fh:
        meta = json.load(fh)
    assert meta["seed"] == 3 and meta["scenes"] == 2 and meta["size"] == [32, 64]
    assert meta["focal"] == pytest.approx(opts.focal * 64) and meta["baseline"] == opts.baseline


def test_correspondence_npz(world):
    root, _ = world
    files = sorted(os.listdir(os.path.join(root, "correspondences")))
    assert files == ["000000_00.npz", "000001_00.npz"]  # default: the first sample per scene
    z = np.load(os.path.join(root, "correspondences", "000001_00.npz"))
    pairs = [(i, j) for i in range(1, 5) for j in range(1, 5) if i != j]
    assert sorted(z.files) == sorted([f"image_{i}" for i in range(1, 5)]
                                     + [f"flow_{i}_{j}" for i, j in pairs]
                                     + [f"valid_{i}_{j}" for i, j in pairs])
    assert z["flow_1_4"].dtype == np.float32 and z["valid_1_4"].dtype == bool
    assert z["image_1"].dtype == np.uint8 and z["image_1"].shape == (32, 64, 3)
    sc = S.make_scene(S.scene_rng(3, 1), (32, 64), S.world_options("easy"))
    flow, valid = S.correspondence(sc, (1, 1), (0, 0))  # I4 -> I1
    np.testing.assert_array_equal(z["valid_4_1"], valid)
    np.testing.assert_allclose(z["flow_4_1"], flow, atol=1e-5)


def test_sample_frames_skip_benchmark_frames():
    assert S.SAMPLE_FRAMES == (0, 1, 2, 3, 4, 5, 6, 7, 13, 14, 15, 16, 17, 18, 19)
    assert S.sample_frames("none") == () and S.sample_frames("first") == (0,)


def test_deterministic_under_seed(world, tmp_path):
    root, _ = world
    again = str(tmp_path / "again")
    S.render_world(again, scenes=2, size=(32, 64), seed=3, difficulty="easy", workers=2)
    for sub in ("data_scene_flow_multiview/training/image_3/000001_07.png",
                "data_scene_flow/training/flow_occ/000000_10.png",
                "data_scene_flow/training/disp_noc_1/000001_10.png"):
        with open(os.path.join(root, sub), "rb") as a, open(os.path.join(again, sub), "rb") as b:
            assert a.read() == b.read(), sub
    other = S.render_view(S.make_scene(S.scene_rng(4, 1), (32, 64), S.world_options("easy")), 0, 7)
    same = S.render_view(S.make_scene(S.scene_rng(3, 1), (32, 64), S.world_options("easy")), 0, 7)
    assert np.abs(other.image.astype(int) - same.image).mean() > 5


# --------------------------------------------------------------------------- options, CLI, tool
def test_bad_options_raise_config_error(tmp_path):
    with pytest.raises(ConfigError, match="difficulty"):
        S.world_options("impossible")
    with pytest.raises(ConfigError, match="colour"):
        S.world_options("easy", colour=1)
    with pytest.raises(ConfigError, match="textureless_objects"):
        S.world_options("easy", textureless_objects=2.0)
    with pytest.raises(ConfigError, match="size"):
        S.render_world(str(tmp_path), scenes=1, size=(8, 8))
    with pytest.raises(ConfigError, match="correspondences"):
        S.render_world(str(tmp_path), scenes=1, size=(32, 32), correspondences="some")


def test_cli_make_synthetic(tmp_path, capsys):
    from flow2stereo_tf.cli import main
    out = str(tmp_path / "w")
    assert main(["make-synthetic", out, "--scenes", "1", "--size", "24x48", "--seed", "1",
                 "--difficulty", "easy", "--option", "objects=1-1", "--correspondences", "none",
                 "--workers", "1", "--quiet"]) == 0
    meta = json.load(open(os.path.join(out, "world.json")))
    assert meta["size"] == [24, 48] and meta["options"]["objects"] == [1, 1]
    assert os.listdir(os.path.join(out, "correspondences")) == []
    assert main(["make-synthetic", out, "--size", "24by48"]) == 2
    assert "--size" in capsys.readouterr().err
    assert main(["make-synthetic", out, "--option", "speed=3"]) == 2
    assert "speed" in capsys.readouterr().err


def test_cli_make_synthetic_folders_layout_and_overwrite_between_layouts(tmp_path):
    from flow2stereo_tf.cli import main
    out = str(tmp_path / "w")
    args = ["make-synthetic", out, "--scenes", "1", "--size", "24x48", "--difficulty", "easy",
            "--correspondences", "none", "--workers", "1", "--quiet"]
    assert main([*args, "--layout", "folders"]) == 0
    assert json.load(open(os.path.join(out, "world.json")))["layout"] == "folders"
    assert sorted(os.listdir(out)) == ["correspondences", "data_scene_flow", "sequences", "world.json"]
    assert sorted(os.listdir(os.path.join(out, "sequences"))) == ["000000_00-08", "000000_13-20"]
    for seq, frames in (("000000_00-08", range(0, 9)), ("000000_13-20", range(13, 21))):
        for side in ("left", "right"):
            assert sorted(os.listdir(os.path.join(out, "sequences", seq, side))) == [f"{t:02d}.png" for t in frames]
    # --overwrite replaces a folders world by a KITTI one without leaving the old layout behind
    assert main([*args, "--overwrite"]) == 0
    assert "sequences" not in os.listdir(out) and "data_scene_flow_multiview" in os.listdir(out)
    with pytest.raises(ConfigError, match="layout"):
        S.render_world(str(tmp_path / "x"), scenes=1, size=(24, 48), layout="flat")


def test_statistics_tool(world):
    root, info = world
    st = info["statistics"]
    assert sum(st["flow_hist"]) == 2 * 32 * 64 * st["flow_gt_density"]
    assert 0 < st["flow_occluded_fraction"] < 1
    res = subprocess.run([sys.executable, "-m", "tools.experiments.synthetic_stats", root],
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    for word in ("flow_occluded_fraction", "disp_occluded_fraction", "textureless", "render"):
        assert word in res.stdout
    # The tool recomputes from the PNGs: same histogram as the in-memory statistics.
    line = [ln for ln in res.stdout.splitlines() if ln.startswith("flow_occluded_fraction")][0]
    assert float(line.split()[-1]) == pytest.approx(st["flow_occluded_fraction"], abs=1e-4)


def test_statistics_tool_record(world, tmp_path):
    """--json: the statistics recomputed from the PNGs equal the renderer's, the world's parameters
    come along, its render time does not (a timing of the host), and the provenance is stamped."""
    import importlib
    root, info = world
    out = str(tmp_path / "worlds.json")
    assert importlib.import_module("tools.experiments.synthetic_stats").main([root, root, "--json", out]) == 0
    with open(out, encoding="utf-8") as f:
        record = json.load(f)
    assert len(record["worlds"]) == 2
    w = record["worlds"][0]
    assert w["world"]["difficulty"] == "easy" and w["world"]["scenes"] == 2 and w["world"]["size"] == [32, 64]
    assert "render_seconds" not in w["world"] and "render_seconds" not in w["statistics"]
    # Recomputed from the PNGs: the 1/64 px flow quantisation moves a few pixels across bin edges.
    for key in ("flow_hist", "disp_hist"):
        got, want = np.asarray(w["statistics"][key]), np.asarray(info["statistics"][key])
        assert got.sum() == want.sum() and np.abs(got - want).max() <= 0.01 * want.sum(), key
    for key in ("flow_occluded_fraction", "disp_occluded_fraction", "textureless_fraction_surface"):
        assert w["statistics"][key] == pytest.approx(info["statistics"][key], abs=1e-4), key
    assert set(record["provenance"]) >= {"cpu", "date", "commit", "command", "versions"}
