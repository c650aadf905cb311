"""tools/experiments/stereo_bias.py's bins against hand-computed numbers."""
import numpy as np
import pytest

from tools.experiments.stereo_bias import bin_rows

# bin_rows rounds to 4 decimals (at most 5e-5 off); a wrong bin or formula is off by 1e-2 or more.


def test_a_uniform_scale_error_shows_the_same_relative_error_in_every_bin():
    exact = np.array([1.0, 3.0, 4.0, 7.0, 12.0, 30.0])
    rows = {r["bin"]: r for r in bin_rows(1.1 * exact, exact)}
    assert list(rows) == ["0-2", "2-5", "5-10", "10-20", ">=20"]
    assert [rows[b]["pixels"] for b in rows] == [1, 2, 1, 1, 1]
    assert rows["2-5"]["share"] == pytest.approx(2 / 6, abs=1e-4)
    assert rows["2-5"]["signed"] == pytest.approx(0.35, abs=1e-4)  # (0.3 + 0.4) / 2
    assert rows[">=20"]["EPE"] == pytest.approx(3.0, abs=1e-4)
    assert all(r["relative"] == pytest.approx(0.1, abs=1e-4) for r in rows.values())


def test_an_offset_is_relative_to_each_pixels_disparity_and_empty_bins_are_left_out():
    exact = np.array([2.0, 4.0, 8.0])
    rows = {r["bin"]: r for r in bin_rows(exact - 0.4, exact)}
    assert list(rows) == ["2-5", "5-10"]
    assert rows["2-5"]["relative"] == pytest.approx((-0.2 - 0.1) / 2, abs=1e-4)
    assert rows["5-10"]["signed"] == pytest.approx(-0.4, abs=1e-4)
