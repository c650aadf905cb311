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


def test_the_centred_window_has_the_offsets_of_the_rule_and_refuses_a_window_larger_than_the_frame():
    from tools.experiments.stereo_bias import center_window
    frame = np.arange(7 * 10).reshape(7, 10)
    assert center_window(frame, (4, 5)).tolist() == frame[1:5, 2:7].tolist()  # (7-4)//2, (10-5)//2
    assert center_window(frame, (7, 10)).tolist() == frame.tolist()
    with pytest.raises(ValueError, match="larger than the frame"):
        center_window(frame, (8, 4))


def test_window_rows_reads_the_models_left_to_right_flow_on_the_visible_pixels_of_the_window():
    """A stand-in model whose flow is u = -(x + 1) (disparity x + 1 at column x of its input): on a
    window starting at column 2 the disparity is the window's column + 1, whatever the frame said."""
    import tensorflow as tf

    from tools.experiments.stereo_bias import window_rows

    def model(images, training=False):
        h, w = images[0].shape[1:3]
        u = -(tf.range(w, dtype=tf.float32) + 1.0)
        return {"full_res": tf.stack([tf.broadcast_to(u, [1, h, w]), tf.zeros([1, h, w])], -1)}

    left = np.zeros((4, 9, 3), np.float32)
    exact = np.full((4, 9), 3.0, np.float32)
    visible = np.ones((4, 9), bool)
    visible[:, 4] = False  # window column 2: disparity 3 there, left out
    row = window_rows(model, [(left, left, exact, visible)], (2, 5))  # columns 2..6 of the frame
    # window columns 0, 1, 3, 4 -> disparities 1, 2, 4, 5 against an exact 3
    assert row["EPE"] == pytest.approx((2 + 1 + 1 + 2) / 4, abs=1e-4)
    rows = {r["bin"]: r for r in row["bins"]}
    assert list(rows) == ["2-5"] and rows["2-5"]["pixels"] == 8
    assert rows["2-5"]["signed"] == pytest.approx(0.0, abs=1e-4)
