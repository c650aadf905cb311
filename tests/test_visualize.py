"""Colour codings against their published definitions and the TF1 golden colouring."""
import os

import numpy as np
import pytest

from flow2stereo_tf import visualize as V

GOLDEN = os.path.join(os.path.dirname(os.path.abspath(__file__)), "data", "tf1_golden")
GOLDEN = os.environ.get("FLOW2STEREO_GOLDEN_DIR") or GOLDEN


def test_colorwheel_matches_baker_definition():
    wheel = V.make_colorwheel()
    assert wheel.shape == (55, 3) and wheel.dtype == np.uint8
    # Segment starts RY15 YG6 GC4 CB11 BM13 MR6: red, yellow, green, cyan, blue, magenta.
    anchors = {0: (255, 0, 0), 15: (255, 255, 0), 21: (0, 255, 0), 25: (0, 255, 255),
               36: (0, 0, 255), 49: (255, 0, 255)}
    for i, rgb in anchors.items():
        assert tuple(wheel[i]) == rgb, i
    # Intermediate colours: floor(255 * i / n) steps (colorcode.cpp integer division).
    hand = {1: (255, 17, 0), 14: (255, 238, 0), 16: (213, 255, 0), 20: (43, 255, 0),
            22: (0, 255, 63), 26: (0, 232, 255), 35: (0, 24, 255), 37: (19, 0, 255),
            48: (235, 0, 255), 50: (255, 0, 213), 54: (255, 0, 43)}
    for i, rgb in hand.items():
        assert tuple(wheel[i]) == rgb, i
    # Every step changes exactly one channel, and only the six anchors are "pure".
    diff = np.abs(np.diff(np.vstack([wheel, wheel[:1]]).astype(int), axis=0))
    assert ((diff > 0).sum(1) == 1).all()
    pure = [i for i, c in enumerate(wheel) if set(c) <= {0, 255}]
    assert pure == sorted(anchors)


def test_flow_to_color_directions_and_saturation():
    flow = np.array([[[0, 0], [0, 1], [-1, 0], [0, -1], [2, 0], [0.5, 0]]], float)
    c = V.flow_to_color(flow, max_flow=1.0)
    assert tuple(c[0, 0]) == (255, 255, 255)        # no motion: white
    assert tuple(c[0, 1]) == (255, 229, 0)          # down: between wheel 13 and 14
    assert tuple(c[0, 2]) == (0, 209, 255)          # left: wheel 27
    assert tuple(c[0, 3]) == (88, 0, 255)           # up: between wheel 40 and 41
    assert tuple(c[0, 4]) == (191, 0, 0)            # right, beyond max_flow: 0.75 * red
    assert tuple(c[0, 5]) == (255, 127, 127)        # right, half radius: half saturated
    # Default max_flow = the largest |w|; unknown vectors and invalid pixels are black.
    f2 = np.array([[[4, 0], [np.nan, 0], [1e10, 0], [0, 0]]], float)
    c2 = V.flow_to_color(f2, valid=np.array([[1, 1, 1, 0]]))
    assert tuple(c2[0, 0]) == (255, 0, 0)
    assert (c2[0, 1:] == 0).all()


@pytest.mark.parametrize("case", ["128x256", "100x200"])
def test_flow_to_color_tf1_matches_golden(case):
    color_path = os.path.join(GOLDEN, "ddflow_test", f"flow_est_color_ddflow_{case}.npy")
    if not os.path.isfile(color_path):
        pytest.fail(f"TF1 golden data not found at {color_path} (shipped in tests/data/tf1_golden/)")
    flow = np.load(os.path.join(GOLDEN, f"ddflow_{case}", "flow_fw_full_res.npy"))[0]
    ours = V.flow_to_color_tf1(flow, max_flow=256)
    assert ours.shape == flow.shape[:2] + (3,) and ours.dtype == np.float32
    np.testing.assert_allclose(ours, np.load(color_path), atol=1e-3)


def test_flow_to_color_tf1_hand_values():
    f = np.array([[0.0, 0.0], [32.0, 0.0], [0.0, 32.0], [-16.0, 0.0]])
    c = V.flow_to_color_tf1(f, max_flow=256)
    np.testing.assert_allclose(c[0], [1, 1, 1])          # saturation 0
    np.testing.assert_allclose(c[1], [1, 0, 0], atol=1e-7)  # hue 0, saturation 8*32/256 = 1
    np.testing.assert_allclose(c[2], [0.5, 1, 0], atol=1e-7)  # hue 1/4
    np.testing.assert_allclose(c[3], [0.5, 1, 1], atol=1e-7)  # hue 1/2, saturation 1/2


def test_disparity_to_color_kitti_map():
    d = np.array([[0.0, 5.7, 50.0, 100.0, 200.0, -1.0]])
    c = V.disparity_to_color(d, max_disp=100)
    # Bins of weight 114, 185, 114, 174, ... / 1000: 5.7 is half-way black -> blue.
    assert tuple(c[0, 0]) == (0, 0, 0)
    assert tuple(c[0, 1]) == (0, 0, 127)
    assert tuple(c[0, 2]) == (127, 127, 127)  # half-way magenta (0.413) -> green (0.587)
    assert tuple(c[0, 3]) == (255, 255, 255) and tuple(c[0, 4]) == (255, 255, 255)
    assert tuple(c[0, 5]) == (0, 0, 0)


def test_flow_error_image_devkit_rules():
    h, w = 5, 6
    gt = np.zeros((h, w, 2)); gt[..., 0] = 100.0
    pred = gt.copy()
    occ = np.zeros((h, w), bool)
    noc = np.zeros((h, w), bool)
    occ[2, 2] = noc[2, 2] = True          # exact: n_err 0 -> dark blue
    occ[2, 4] = True                      # error 4 on |gt| 100: min(4/3, 0.8) -> [0.5, 1)
    pred[2, 4, 0] += 4.0                  # ... and outside noc: half brightness
    occ[0, 0] = True                      # border pixels paint nothing
    img = V.flow_error_image(pred, gt, occ, noc)
    assert img.shape == (h, w, 3) and img.dtype == np.uint8
    assert (img[1:4, 1] == (49, 54, 149)).all()
    assert (img[1:4, 2] == (49, 54, 149)).all()
    # Columns 3..5 belong to (2,4)'s block, painted after (2,2)'s: column 3 overwritten.
    assert (img[1:4, 3:6] == (112, 121, 124)).all()
    assert (img[0, :] == 0).all() and (img[4, :] == 0).all() and (img[:, 0] == 0).all()


def test_error_image_log_bins_and_disparity():
    gt = np.full((3, 3), 10.0)
    occ = np.zeros((3, 3), bool); occ[1, 1] = True
    for err, rgb in ((0.1, (49, 54, 149)), (10.0, (253, 174, 97)), (1000.0, (165, 0, 38))):
        img = V.disparity_error_image(gt + err, gt, occ, occ)
        assert (img.reshape(-1, 3) == rgb).all(), err   # 3x3 dilation fills the image
    lin = V.disparity_error_image(gt + 2.5, gt, occ, np.zeros((3, 3)), log_colors=False)
    assert (lin.reshape(-1, 3) == (127, 0, 0)).all()    # grey 2.5/5, red only off noc
