"""The demo figure: panels where the layout says, upscaled to the minimum width, ground truth and
predictions on one colour scale per row, teacher error beside student error, a labelled error key,
and a title and notes that say what the figure shows."""
import json

import numpy as np
import pytest

from flow2stereo_tf.demo import figure as df
from flow2stereo_tf.errors import DataError
from flow2stereo_tf.visualize import KITTI_LOG_COLORS, disparity_to_color, flow_error_image, flow_to_color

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
        disps={"teacher": 0.5 * disp_gt, "student": 2.0 * disp_gt},
        right_image=rng.integers(0, 256, (H, W, 3), dtype=np.uint8), sample="000007",
        steps={"teacher": 420, "student": 200}, pairs=12,
        pooled_epe={"teacher": {"flow": 3.67, "disparity": 2.21}, "student": {"flow": 3.50, "disparity": 1.91}})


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
        if not p.name.startswith(("legend", "error_key")):
            assert (p.w, p.h) == (k * W, k * H), p.name
        assert p.y + p.h <= fig.shape[0] and p.x + p.w <= fig.shape[1]


def test_rows_and_titles(figure):
    _, layout = figure
    rows = {}
    for p in layout:
        rows.setdefault(p.row, []).append(p.name)
    assert rows[0] == ["image", "gt_flow", "teacher_flow", "student_flow", "legend_wheel"]
    assert rows[1] == ["right_image", "gt_disparity", "teacher_disparity", "student_disparity",
                       "legend_disparity"]
    assert rows[2] == ["teacher_flow_error", "student_flow_error", "teacher_disparity_error",
                       "student_disparity_error", "legend_error"]
    assert rows[3] == ["error_key"]
    assert all(p.title for p in layout)


def test_no_panel_is_empty(figure):
    """Every slot of the grid holds a panel (no gap in a row), and none is a white box."""
    fig, layout = figure
    grid = [p for p in layout if p.name != "error_key"]
    n_cols = max(p.col for p in grid)
    for row in range(3):
        assert sorted(p.col for p in grid if p.row == row) == list(range(n_cols + 1)), row
    for p in layout:
        crop = _crop(fig, p)
        assert (crop != 255).any(axis=-1).mean() > 0.01, p.name


def test_the_right_image_is_in_the_disparity_row(figure):
    fig, layout = figure
    panel = _by_name(layout)["right_image"]
    assert panel.title == "right image (t)"
    np.testing.assert_array_equal(_crop(fig, panel), _blocks(_inputs().right_image, 8))


def test_title_names_the_world_the_pair_the_steps_and_the_upscaling():
    h, w, k = 64, 192, 2
    first, second = df.title_lines(_inputs(), h, w, k)
    assert "synthetic world" in first and "scene 000007 (frames 10, 11)" in first
    assert "teacher (stage 1, L_p) trained 420 steps" in second
    assert "student (stage 2, v3) trained 200 steps" in second
    assert "64x192 frame upscaled 2x, nearest neighbour" in second


def test_error_key_labels_every_colour_with_its_range():
    assert df.error_key_labels() == ["< 1/16", "1/16-1/8", "1/8-1/4", "1/4-1/2", "1/2-1", "1-2", "2-4",
                                     "4-8", "8-16", ">= 16"]
    assert "max(3 px, 5 %" in df.KEY_TITLE


def test_error_key_shows_the_ten_colours_in_order(figure):
    fig, layout = figure
    key = _by_name(layout)["error_key"]
    strip = _crop(fig, key)[key.h // 2]
    for i, colour in enumerate(KITTI_LOG_COLORS[:, 2:5].astype(np.uint8)):
        x = int((i + 0.4) * key.w / len(KITTI_LOG_COLORS))
        np.testing.assert_array_equal(strip[x], colour)


def test_notes_say_what_darkened_means_and_why_one_pair_can_disagree_with_the_table():
    notes = " ".join(df.note_lines(_inputs()))
    assert "darkened (half brightness): occluded" in notes and "black: no ground truth" in notes
    assert "this scene alone" in notes and "pools all 12 scenes" in notes
    assert "teacher flow 3.67 / disparity 2.21 px, student flow 3.50 / disparity 1.91 px" in notes


def test_the_error_panel_legend_shows_visible_occluded_and_missing_pixels(figure):
    """The legend's example colour is drawn as the error maps draw it: full, half, black."""
    fig, layout = figure
    legend = _crop(fig, _by_name(layout)["legend_error"])
    swatch = legend[:, 15]
    colours = {tuple(c) for c in swatch}
    example = KITTI_LOG_COLORS[4, 2:5]
    assert tuple(example.astype(np.uint8)) in colours
    assert tuple(np.floor(example * 0.5).astype(np.uint8)) in colours
    assert (0, 0, 0) in colours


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
    np.testing.assert_array_equal(back.right_image, inputs.right_image)
    assert (back.sample, back.steps, back.pairs) == ("000007", {"teacher": 420, "student": 200}, 12)
    assert back.pooled_epe == inputs.pooled_epe


def test_demo_folder_gives_the_steps_and_the_pooled_epes(tmp_path):
    """Steps from each run folder's newest checkpoint name, EPE-all and pair count from summary.json."""
    for model, steps in (("teacher", (100, 420)), ("student", (200,))):
        ckpts = tmp_path / model / "checkpoints"
        ckpts.mkdir(parents=True)
        for n in steps:
            (ckpts / f"ckpt-{n}.index").write_bytes(b"")
    summary = {m: {"flow": {"EPE-all": f}, "stereo": {"EPE-all": d}, "protocol": {"num_images": 12}}
               for m, f, d in (("teacher", 3.7, 2.2), ("student", 3.5, 1.9))}
    (tmp_path / "summary.json").write_text(json.dumps(summary))
    bare = df.FigureInputs(*(getattr(_inputs(), k) for k in ("image", "flow_gt", "flow_valid_occ",
                                                           "flow_valid_noc", "disp_gt", "disp_valid_occ",
                                                           "disp_valid_noc", "flows", "disps")))
    info = df.with_demo_info(bare, str(tmp_path))
    assert info.steps == {"teacher": 420, "student": 200}
    assert info.pairs == 12
    assert info.pooled_epe == {"teacher": {"flow": 3.7, "disparity": 2.2},
                               "student": {"flow": 3.5, "disparity": 1.9}}
    # The demo draws before it writes its summary: an older summary.json is not read then.
    drawn = df.with_demo_info(bare, str(tmp_path), summary=False)
    assert drawn.pooled_epe == {} and drawn.pairs == 0 and drawn.steps == info.steps


def test_not_a_demo_folder(tmp_path):
    with pytest.raises(DataError, match="not a finished demo folder"):
        df.inputs_from_demo(str(tmp_path))
