"""tools.lab.occlusion_breakdown: regions, the out-of-frame bins and the patch's hallucinated pixels,
against hand-counted fields and a brute force over the pixels."""
import numpy as np
import pytest

from tools.lab.occlusion_breakdown import OUTSIDE_BINS, breakdown, outside_distance, patch_bins


def brute_distance(x, y, top, left, bottom, right):
    """Distance of (x, y) to the rectangle, by the nearest of a dense grid on it (numpy, slow)."""
    gx = np.clip(x, left, right)
    gy = np.clip(y, top, bottom)
    return float(np.hypot(x - gx, y - gy))


def test_outside_distance_matches_a_brute_force_per_pixel():
    rng = np.random.default_rng(0)
    flow = rng.uniform(-12, 12, size=(7, 9, 2))
    got = outside_distance(flow, 1, 2, 5, 6)
    for y in range(7):
        for x in range(9):
            want = brute_distance(x + flow[y, x, 0], y + flow[y, x, 1], 1, 2, 5, 6)
            assert got[y, x] == pytest.approx(want, abs=1e-12)


def test_breakdown_bins_out_of_frame_pixels_by_distance():
    # A 4x10 frame moving 3 px right: column x lands at x + 3, out of frame for x >= 7, at
    # distances 1, 2, 3 (x = 7, 8, 9).  The prediction is off by 1 px everywhere but by 4 px in
    # column 9, so each bin's EPE is known exactly.
    h, w = 4, 10
    gt = np.zeros((h, w, 2))
    gt[..., 0] = 3.0
    noc = np.ones((h, w), bool)
    noc[:, 7:] = False
    scene = {"flow_gt": gt, "flow_valid_occ": np.ones((h, w), bool), "flow_valid_noc": noc}
    pred = gt.copy()
    pred[..., 1] += 1.0
    pred[:, 9, 1] += 3.0
    out = breakdown(lambda d, kind: pred, [scene])
    assert out["occ-out-of-frame"]["pixels"] == 12 and out["occ-in-frame"]["pixels"] == 0
    assert out["occ-out-of-frame"]["EPE"] == pytest.approx((8 * 1 + 4 * 4) / 12)
    bins = out["out-of-frame bins"]
    assert list(bins) == ["0-2", "2-5", "5-10", ">=10"] and len(bins) == len(OUTSIDE_BINS)
    assert bins["0-2"]["pixels"] == 8 and bins["0-2"]["EPE"] == pytest.approx(1.0)
    assert bins["2-5"]["pixels"] == 4 and bins["2-5"]["EPE"] == pytest.approx(4.0)
    assert bins["5-10"]["pixels"] == 0 and bins["5-10"]["EPE"] is None
    assert bins["0-2"]["share"] == pytest.approx(8 / 12)


def test_patch_bins_counts_targets_leaving_the_patch_inside_the_frame():
    # Crop = frame, patch = frame minus nothing in rows, so the patch's window is drawn only in x:
    # a 6x20 frame, a 6x10 patch, flow +4 px in x; confident where the match is in the frame.
    h, w = 6, 20
    flow = np.zeros((h, w, 2))
    flow[..., 0] = 4.0
    confident = np.arange(w)[None, :].repeat(h, 0) + 4 <= w - 1
    result = patch_bins([(flow, confident)], (h, w), (h, w), (h, 10), draws=50, seed=1)
    # in every patch the last 4 columns (if confident and in the frame) land outside it, at 1..4 px
    rng = np.random.default_rng(1)
    want_bins = np.zeros(2, int)
    want_conf = 0
    for _ in range(50):
        y0 = rng.integers(0, 1) + rng.integers(0, 1)
        x0 = rng.integers(0, 1) + rng.integers(0, 11)
        cols = np.arange(x0, x0 + 10)
        conf = cols + 4 <= w - 1
        want_conf += int(conf.sum()) * h
        dist = np.maximum(cols + 4 - (x0 + 9), 0)
        want_bins[0] += int((conf & (dist > 0) & (dist <= 2)).sum()) * h
        want_bins[1] += int((conf & (dist > 2) & (dist <= 5)).sum()) * h
        assert y0 == 0
    assert result["bins"]["0-2"]["pixels"] == want_bins[0]
    assert result["bins"]["2-5"]["pixels"] == want_bins[1]
    assert result["bins"][">=10"]["pixels"] == 0
    assert result["share"] == pytest.approx(want_bins.sum() / want_conf)
