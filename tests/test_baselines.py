"""Classical baselines through the evaluation code, on hand-made pairs and real Middlebury data."""
import numpy as np
import pytest

from flow2stereo_tf.evaluation import baselines as B
from flow2stereo_tf.evaluation import loop as evaluation_loop
from tools.lab.motorcycle import motorcycle_sample


def test_interpolate_background_devkit_rule():
    values = np.array([[5.0, 0, 0, 3.0, 0],
                       [0, 4.0, 0, 6.0, 0],
                       [0, 0, 0, 0, 0]])
    valid = np.array([[1, 0, 0, 1, 0],
                      [0, 1, 0, 1, 0],
                      [0, 0, 0, 0, 0]], bool)
    out = B.interpolate_background(values, valid)
    # Gaps take min(left, right); row ends copy the nearest valid value; the
    # all-invalid bottom row copies the last filled row.
    np.testing.assert_array_equal(out[0], [5, 3, 3, 3, 3])
    np.testing.assert_array_equal(out[1], [4, 4, 4, 6, 6])
    np.testing.assert_array_equal(out[2], out[1])
    # Flow: per channel.
    flow = np.stack([values, -values], -1)
    out2 = B.interpolate_background(flow, valid)
    np.testing.assert_array_equal(out2[0, :, 1], [-5, -5, -5, -3, -3])


def _texture(h, w, seed=0):
    import cv2
    rng = np.random.RandomState(seed)
    base = rng.rand(h // 4 + 1, w // 4 + 1)
    img = cv2.resize(base, (w + 8, h + 8), interpolation=cv2.INTER_CUBIC)
    img += 0.3 * rng.rand(h + 8, w + 8)
    img = (255 * (img - img.min()) / np.ptp(img)).astype(np.uint8)
    return np.repeat(img[..., None], 3, -1)


def test_dis_recovers_a_known_shift():
    tex = _texture(96, 128)
    img1 = tex[4:100, 4:132]
    img2 = tex[2:98, 1:129]   # content moves by (u, v) = (+3, +2)
    flow = B.opencv_flow_predictor()(img1, img2)
    assert flow.shape == (96, 128, 2) and flow.dtype == np.float32
    inner = flow[8:-8, 8:-8]
    assert np.median(inner[..., 0]) == pytest.approx(3.0, abs=0.25)
    assert np.median(inner[..., 1]) == pytest.approx(2.0, abs=0.25)


def test_zero_flow_predictor():
    img = np.zeros((4, 5, 3), np.uint8)
    f = B.zero_flow_predictor()(img, img)
    assert f.shape == (4, 5, 2) and not f.any()


@pytest.fixture(scope="module")
def motorcycle():
    pytest.importorskip("skimage", reason="scikit-image (the [test] extra) ships the Motorcycle pair")
    return motorcycle_sample()


def test_motorcycle_sample_conventions(motorcycle):
    d = motorcycle.load()
    assert d["image_1"].shape == (500, 741, 3)
    assert d["disp_valid_occ"].mean() == pytest.approx(1 - 27226 / (500 * 741))
    assert d["disp_valid_noc"].sum() <= d["disp_valid_occ"].sum()
    np.testing.assert_array_equal(d["flow_gt"][..., 0], -d["disp_gt"])
    assert d["image_3"] is d["image_2"]


def test_motorcycle_perfect_prediction_is_zero(motorcycle):
    gt_flow = motorcycle.load()["flow_gt"]
    r = evaluation_loop.evaluate_predictor(lambda a, b: gt_flow, [motorcycle], progress=False)
    for section, keys in (("flow", ("EPE-all", "EPE-noc", "Fl-all", "Fl-noc")),
                          ("stereo", ("EPE-all", "EPE-noc", "D1-all", "D1-noc"))):
        for k in keys:
            assert r[section][k] == 0.0, (section, k)


def test_opencv_baselines_on_motorcycle(motorcycle):
    r = B.baseline_results([motorcycle], dataset="motorcycle", progress=False, num_disparities=64)
    cv, zero = r["opencv"], r["zero_flow"]
    # data_and_formats.md section 4: SGBM-3way 64 disp, KITTI background fill: D1 8.4 %,
    # EPE 1.53; DIS-medium: Fl 16.8 %, EPE 2.63.
    assert 6.0 < cv["stereo"]["D1-all"] < 11.0
    assert 1.2 < cv["stereo"]["EPE-all"] < 2.0
    assert 14.0 < cv["flow"]["Fl-all"] < 20.0
    assert 2.2 < cv["flow"]["EPE-all"] < 3.1
    # Every GT disparity is > 7 px, so zero flow misses every pixel.
    assert zero["stereo"]["D1-all"] == 100.0 and zero["flow"]["Fl-all"] == 100.0
    assert zero["stereo"]["EPE-all"] == pytest.approx(34.34, abs=0.01)  # mean valid d
