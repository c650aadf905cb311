"""tools.lab.constraints.consistency (tools/experiments/error_consistency.py): rho on hand-built error fields with known answers."""
import numpy as np
import pytest

from flow2stereo_tf.views import PAIRS
from tools.lab.constraints import consistency

H, W = 24, 32


@pytest.fixture(scope="module")
def tool():
    return consistency


def _ones():
    return {p: np.ones((1, H, W, 1), np.float32) for p in PAIRS}


def _interior(border=2):
    """Masks without a border: a sampled leg near the edge reads the warp's zero padding."""
    m = _ones()
    for p in PAIRS:
        m[p][:, :border] = m[p][:, -border:] = 0
        m[p][:, :, :border] = m[p][:, :, -border:] = 0
    return m


def _zero_world():
    """Exact maps: a static scene at zero disparity (every map 0): every constraint holds."""
    return {p: np.zeros((1, H, W, 2), np.float32) for p in PAIRS}


def test_exact_maps_have_no_residual_error(tool):
    exact = _zero_world()
    s = tool.summarise([tool.consistency_sums(exact, exact, _ones(), _ones())])
    for family in tool.FAMILIES:
        assert s[family]["pixels"] == 4 * H * W  # 4 corners
        assert s[family]["rms_residual_error"] == 0 and s[family]["rms_exact_residual"] == 0
        assert s[family]["rho"] is None  # no error at all: undefined


def test_a_shared_translation_is_invisible_and_independent_errors_are_seen(tool, rng):
    exact = _zero_world()
    # One constant error per map kind and direction cancels in the quadrilateral: with the
    # stereo maps ab, cd off by s and the flows ac, bd off by delta (signs follow the direction),
    # r_u = s + delta_u - delta_u - s = 0 and r_v = delta_v - delta_v = 0 at every corner.
    shared = {}
    for (i, j) in PAIRS:
        stereo = {i, j} in ({1, 2}, {3, 4})
        flow = {i, j} in ({1, 3}, {2, 4})
        e = np.zeros((1, H, W, 2), np.float32)
        if stereo:
            e[..., 0] = 0.7 if i < j else -0.7
        elif flow:
            e[..., :] = (0.5, -0.3) if i < j else (-0.5, 0.3)
        shared[(i, j)] = e
    s = tool.summarise([tool.consistency_sums(shared, exact, _interior(), _ones())])
    assert s["quadrilateral"]["rho"] == pytest.approx(0.0, abs=1e-6)
    assert s["quadrilateral"]["rms_legs_error_independent"] > 0.3
    # Independent errors on every pixel of every map: rho near 1 (sampling at p + w_ab of the
    # noisy teacher mixes neighbours, which the leg errors include as well).
    noisy = {p: rng.normal(0, 0.4, (1, H, W, 2)).astype(np.float32) for p in PAIRS}
    s = tool.summarise([tool.consistency_sums(noisy, exact, _ones(), _ones())])
    for family in tool.FAMILIES:
        assert 0.85 < s[family]["rho"] < 1.15, (family, s[family]["rho"])
    # Errors that reinforce: the triangle via stereo, w_ad = w_ab + w_bd(p + w_ab); an error
    # +e on ad and -e on ab doubles its residual: rho = 2 / sqrt(2) with bd exact.
    opposed = _zero_world()
    opposed[(1, 4)][..., 0] = 0.2
    opposed[(1, 2)][..., 0] = -0.2
    # Corner 1 has rho = 2 / sqrt(2); in the other corners these maps are sampled legs or absent,
    # so the pooled figure stays above 1.
    sums = tool.consistency_sums(opposed, exact, _ones(), _ones())
    assert tool.summarise([sums])["triangle_via_stereo"]["rho"] > 1.0


def test_masks_select_the_pixels(tool, rng):
    exact = _zero_world()
    noisy = {p: rng.normal(0, 0.4, (1, H, W, 2)).astype(np.float32) for p in PAIRS}
    half = _ones()
    for p in PAIRS:
        half[p][:, :, W // 2:] = 0
    s = tool.summarise([tool.consistency_sums(noisy, exact, half, _ones())])
    assert s["quadrilateral"]["pixels"] == 4 * H * (W // 2)
    # The flow legs' error share in the mask: about half of their visible error.
    assert 0.4 < s["quadrilateral"]["flow_error_share_in_mask"] < 0.6
