"""The demo figure: panels where the layout says, upscaled to the minimum width, ground truth and
predictions on one colour scale per row, teacher error beside student error."""
import numpy as np
import pytest

from flow2stereo_tf.errors import DataError
from flow2stereo_tf.visualize import disparity_to_color, flow_error_image, flow_to_color
from flow2stereo_tf.workflow import demo_figure as df

H, W = 16, 48


def _inputs():
    rng = np.random.default_rng(0)
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float64)
    flow_gt = np.stack([xx / W * 6.0 - 3.0, yy / H * 2.0], -1)      # |w| up to ~3.6 px
    disp_gt = 1.0 + xx / W * 9.0                                       # 1 .. 10 px
    ones = np.ones((H, W), bool)
    noc = ones.copy()
    noc[:, :4] = False
    return df.FigureInputs(
        image=rng.integers(0, 256, (H, W, 3), dtype=np.uint8), flow_gt=flow_gt,
        flow_valid_occ=ones, flow_valid_noc=noc, disp_gt=disp_gt, disp_valid_occ=ones,
        disp_valid_noc=noc,
        # the teacher halves every motion, the student doubles it: a shared scale tells them apart
        flows={"teacher": 0.5 * flow_gt, "student": 2.0 * flow_gt},
        disps={"teacher": 0.5 * disp_gt, "student": 2.0 * disp_gt})


def _crop(fig, panel):
    return fig[panel.y:panel.y + panel.h, panel.x:panel.x + panel.w]


def _by_name(layout):
    return {p.name: p for p in layout}


def _blocks(rgb, k):
    return np.repeat(np.repeat(rgb, k, 0), k, 1)


@pytest.fixture(scope="module")
def figure():
    return df.build_figure(_inputs(), min_width=384)


def test_every_panel_is_at_least_the_minimum_width(figure):
    fig, layout = figure
    k = 8  # ceil(384 / 48)
    for p in layout:
        if not p.name.startswith("legend"):
            assert (p.w, p.h) == (k * W, k * H), p.name
        assert p.y + p.h <= fig.shape[0] and p.x + p.w <= fig.shape[1]


def test_rows_and_titles(figure):
    _, layout = figure
    rows = {}
    for p in layout:
        rows.setdefault(p.row, []).append(p.name)
    assert rows[0] == ["image", "gt_flow", "teacher_flow", "student_flow", "legend_wheel"]
    assert rows[1] == ["gt_disparity", "teacher_disparity", "student_disparity", "legend_disparity"]
    assert rows[2] == ["teacher_flow_error", "student_flow_error", "teacher_disparity_error",
                       "student_disparity_error", "legend_error"]
    assert all(p.title for p in layout)


def test_flow_row_shares_the_ground_truth_scale(figure):
    fig, layout = figure
    panels = _by_name(layout)
    inputs = _inputs()
    scale = float(np.hypot(inputs.flow_gt[..., 0], inputs.flow_gt[..., 1]).max())
    for name, flow in (("gt_flow", inputs.flow_gt), ("teacher_flow", inputs.flows["teacher"]),
                       ("student_flow", inputs.flows["student"])):
        expected = _blocks(flow_to_color(flow, max_flow=scale), 8)
        np.testing.assert_array_equal(_crop(fig, panels[name]), expected, err_msg=name)
    # Each panel on its own maximum would make 0.5x, 1x and 2x the same picture; a shared one does not.
    assert not np.array_equal(_crop(fig, panels["gt_flow"]), _crop(fig, panels["student_flow"]))
    assert not np.array_equal(_crop(fig, panels["gt_flow"]), _crop(fig, panels["teacher_flow"]))


def test_disparity_row_shares_the_ground_truth_scale(figure):
    fig, layout = figure
    panels = _by_name(layout)
    inputs = _inputs()
    for name, disp in (("gt_disparity", inputs.disp_gt), ("teacher_disparity", inputs.disps["teacher"]),
                       ("student_disparity", inputs.disps["student"])):
        expected = _blocks(disparity_to_color(disp, max_disp=1.0 + 9.0 * (W - 1) / W), 8)
        np.testing.assert_array_equal(_crop(fig, panels[name]), expected, err_msg=name)


def test_error_panels_and_their_titles(figure):
    fig, layout = figure
    panels = _by_name(layout)
    inputs = _inputs()
    expected = _blocks(flow_error_image(inputs.flows["student"], inputs.flow_gt,
                                        inputs.flow_valid_occ, inputs.flow_valid_noc), 8)
    np.testing.assert_array_equal(_crop(fig, panels["student_flow_error"]), expected)
    # EPE by hand: the teacher is off by |0.5 w|, the student by |w|, over every pixel.
    mag = np.hypot(inputs.flow_gt[..., 0], inputs.flow_gt[..., 1])
    assert panels["teacher_flow_error"].title.endswith(f"(EPE {0.5 * mag.mean():.2f} px)")
    assert panels["student_flow_error"].title.endswith(f"(EPE {mag.mean():.2f} px)")
    assert panels["student_flow_error"].col == panels["teacher_flow_error"].col + 1


def test_color_wheel_rim_is_the_shared_scale():
    wheel = df.color_wheel(41, 4.0)
    # The rightmost point of the disc is (u, v) = (4, 0): full saturation at +u.
    np.testing.assert_array_equal(wheel[20, 40], flow_to_color(np.array([[[4.0, 0.0]]]), max_flow=4.0)[0, 0])
    np.testing.assert_array_equal(wheel[0, 0], [255, 255, 255])   # outside the disc
    np.testing.assert_array_equal(wheel[20, 20], [255, 255, 255])  # zero motion is white


def test_disparity_bar_runs_from_zero_to_the_scale():
    bar = df.disparity_bar(50, 3, 10.0)
    np.testing.assert_array_equal(bar[-1, 0], disparity_to_color(np.zeros((1, 1)), max_disp=10.0)[0, 0])
    np.testing.assert_array_equal(bar[0, 0], disparity_to_color(np.full((1, 1), 10.0), max_disp=10.0)[0, 0])


def test_upscale_factor():
    assert df.upscale_factor(192, 384) == 2
    assert df.upscale_factor(200, 384) == 2
    assert df.upscale_factor(1242, 384) == 1


def test_missing_prediction_is_a_clear_error():
    inputs = _inputs()
    del inputs.flows["teacher"]
    with pytest.raises(DataError, match="teacher"):
        df.build_figure(inputs)


def test_inputs_round_trip(tmp_path):
    inputs = _inputs()
    path = df.save_inputs(str(tmp_path / "images" / "figure_inputs.npz"), inputs)
    back = df.inputs_from_demo(str(tmp_path))
    assert path.endswith(df.INPUTS_FILE)
    np.testing.assert_array_equal(back.flows["student"], inputs.flows["student"])
    np.testing.assert_array_equal(back.disp_valid_noc, inputs.disp_valid_noc)


def test_not_a_demo_folder(tmp_path):
    with pytest.raises(DataError, match="not a finished demo folder"):
        df.inputs_from_demo(str(tmp_path))
