"""Stage 2's references: the nearest / inpainting fills and the oracle's ground-truth targets.

The fills are checked against a numpy brute-force nearest neighbour; the oracle's targets
against the rig's geometry (a rectified stereo pair has v = 0 and u = -f b / depth) and
against the exact maps of the world's own correspondence files.
"""
import json
import os

import numpy as np
import pytest

from flow2stereo_tf.data.kitti import find_multiview_samples
from flow2stereo_tf.data.synthetic import render_view, render_world
from flow2stereo_tf.errors import DataError, ShapeError
from flow2stereo_tf.made_by import made_by
from flow2stereo_tf.training.stage2.targets import read_meta, read_targets, targets_path, write_targets_file
from tools.lab.oracle_targets import world_scene, write_ground_truth_targets
from tools.lab.stage2_references import fill, inpaint_fill, nearest_fill


def _coords(h, w):
    ys, xs = np.mgrid[0:h, 0:w]
    return np.stack([ys, xs], -1).astype(np.float32)


def test_nearest_fill_takes_the_value_of_the_nearest_known_pixel():
    rng = np.random.default_rng(3)
    h, w = 23, 31
    known = rng.random((h, w)) < 0.08
    out = nearest_fill(_coords(h, w), known)  # the filled value is its source's position
    ky, kx = np.nonzero(known)
    for y, x in zip(*np.nonzero(~known)):
        best = np.sqrt(((ky - y) ** 2 + (kx - x) ** 2).min())
        sy, sx = out[y, x]
        assert known[int(sy), int(sx)]
        got = np.hypot(sy - y, sx - x)
        assert got <= best * 1.03 + 1e-6, (y, x, got, best)  # OpenCV's 5x5 mask: within 2 %
    np.testing.assert_array_equal(out[known], _coords(h, w)[known])


def test_inpaint_fill_puts_the_known_pixels_back_whatever_opencv_returns(monkeypatch):
    """Another OpenCV may change known pixels a little: the fill restores them itself."""
    from tools.lab import stage2_references as fill_module
    values = np.random.default_rng(1).normal(size=(7, 10, 2)).astype(np.float32)
    known = np.zeros((7, 10), bool)
    known[1:4, 2:9] = True
    calls = []

    def inpaint_moving_every_pixel(src, mask, radius, flags):
        calls.append(mask.copy())
        return src + np.float32(100.0)

    monkeypatch.setattr(fill_module.cv2, "inpaint", inpaint_moving_every_pixel)
    out = inpaint_fill(values, known)
    assert len(calls) == 2 and all(np.array_equal(m, (~known).astype(np.uint8)) for m in calls)
    np.testing.assert_array_equal(out[known], values[known])
    np.testing.assert_array_equal(out[~known], values[~known] + np.float32(100.0))  # OpenCV's fill


def test_fills_keep_known_values_and_handle_the_edge_cases():
    values = np.random.default_rng(0).normal(size=(9, 11, 2)).astype(np.float32)
    known = np.zeros((9, 11), bool)
    known[2:5, 3:8] = True
    for method in ("nearest", "inpaint"):
        out = fill(values, known, method)
        np.testing.assert_array_equal(out[known], values[known])
        assert np.isfinite(out).all()
        if method == "nearest":  # every value is a copy of a known one, channel by channel
            for c in range(2):
                assert set(out[..., c].ravel()) <= set(values[known][:, c])
        np.testing.assert_array_equal(fill(values, np.ones_like(known), method), values)
        np.testing.assert_array_equal(fill(values, np.zeros_like(known), method), 0 * values)
    # a constant field stays constant under inpainting
    const = np.full((9, 11, 1), 2.5, np.float32)
    np.testing.assert_allclose(inpaint_fill(const, known), const, atol=1e-5)
    with pytest.raises(ShapeError):
        nearest_fill(values, known[:, :5])
    with pytest.raises(ValueError):
        fill(values, known, "bilinear")


@pytest.fixture(scope="module")
def tiny_world(tmp_path_factory):
    root = str(tmp_path_factory.mktemp("oracle") / "world")
    render_world(root, scenes=1, size=(32, 64), seed=4, correspondences="first")
    return root


def test_oracle_targets_are_the_worlds_exact_visible_maps(tiny_world, tmp_path):
    samples = find_multiview_samples(tiny_world, ("training",))
    first = [s for s in samples if s.frame == 0]
    counts = write_ground_truth_targets(tiny_world, first, str(tmp_path))
    assert counts["written"] == 1
    flows, masks = read_targets(targets_path(str(tmp_path), first[0].name))
    # against the world's own correspondence file of the same sample (written by render_world)
    corr = np.load(os.path.join(tiny_world, "correspondences", "000000_00.npz"))
    for (i, j), flow in flows.items():
        valid = corr[f"valid_{i}_{j}"]
        np.testing.assert_array_equal(masks[(i, j)][..., 0] > 0.5, valid)
        np.testing.assert_allclose(flow[valid], corr[f"flow_{i}_{j}"][valid], atol=1 / 128 + 1e-6)
        assert not flow[~valid].any()
    # geometry: left t -> right t is purely horizontal, u = -f b / depth
    world = json.load(open(os.path.join(tiny_world, "world.json")))
    scene = world_scene(world, "000000")
    depth = render_view(scene, 0, 0).depth
    valid = masks[(1, 2)][..., 0] > 0.5
    expected_u = -world["focal"] * world["baseline"] / depth[valid]
    np.testing.assert_allclose(flows[(1, 2)][valid][:, 0], expected_u, atol=1 / 128 + 1e-4)
    np.testing.assert_allclose(flows[(1, 2)][valid][:, 1], 0.0, atol=1 / 128)
    # re-run: complete files are skipped
    assert write_ground_truth_targets(tiny_world, first, str(tmp_path))["skipped"] == 1
    # a complete file that a teacher made (its record names a model) is the oracle's no more
    path = targets_path(str(tmp_path), first[0].name)
    write_targets_file(path, flows, masks, meta={
        "sample": first[0].name, "made_by": made_by({"path": "/runs/t", "sha256": "t" * 64}, {}, first[0].paths)})
    assert write_ground_truth_targets(tiny_world, first, str(tmp_path))["written"] == 1
    assert read_meta(path)["made_by"]["model"] is None


def test_oracle_targets_refuse_a_world_that_does_not_reproduce(tiny_world, tmp_path):
    samples = [s for s in find_multiview_samples(tiny_world, ("training",)) if s.frame == 0]
    path = os.path.join(tiny_world, "world.json")
    original = open(path).read()
    try:
        world = json.loads(original)
        world["seed"] += 1
        with open(path, "w") as f:
            json.dump(world, f)
        with pytest.raises(DataError, match="differs"):
            write_ground_truth_targets(tiny_world, samples, str(tmp_path))
    finally:
        with open(path, "w") as f:
            f.write(original)


def test_a_filled_teacher_refuses_an_unknown_method_before_predicting():
    from flow2stereo_tf.config import EvalConfig
    from tools.lab.stage2_references import filled_teacher_predictor
    with pytest.raises(ValueError, match="bilinear"):
        filled_teacher_predictor(None, EvalConfig(), "bilinear")  # no model is run
    assert callable(filled_teacher_predictor(None, EvalConfig(), "inpaint"))
