"""``[data] dataset = folders``: 4-view samples from left/ and right/ frames (data/stereo_folders.py).

The expectations are independent of the finder: frame lists written by hand, the KITTI-layout
finder on the same synthetic world, pixels read back with OpenCV, and the training loop's logs.
"""
import json
import os
import shutil
import warnings

import cv2
import numpy as np
import pytest
import tensorflow as tf

from flow2stereo_tf.config import Config
from flow2stereo_tf.data import pipeline
from flow2stereo_tf.data.datasets import find_training_samples
from flow2stereo_tf.data.image_files import image_header
from flow2stereo_tf.data.kitti import find_multiview_samples
from flow2stereo_tf.data.stereo_folders import FolderFrameWarning, find_folder_samples, natural_key
from flow2stereo_tf.data.synthetic import render_world
from flow2stereo_tf.errors import ConfigError, DataError

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TINY_INI = os.path.join(REPO, "configs", "synthetic_tiny.ini")
STAGE2_INI = os.path.join(REPO, "configs", "stage2_v3.ini")


def write_frame(path, height=40, width=72, seed=0, quality=None):
    os.makedirs(os.path.dirname(path), exist_ok=True)
    image = np.random.default_rng(seed).integers(0, 256, (height, width, 3), dtype=np.uint8)
    params = [cv2.IMWRITE_JPEG_QUALITY, quality] if quality else []
    assert cv2.imwrite(path, image, params)
    return path


def make_sequence(folder, names, **kw):
    for k, name in enumerate(names):
        for side, offset in (("left", 0), ("right", 1000)):
            write_frame(os.path.join(folder, side, name), seed=k + offset, **kw)


# ------------------------------------------------------------------ the layout
def test_natural_order_pairs_consecutive_frames_and_skips_nothing_else(tmp_path):
    names = [f"f{i}.png" for i in range(1, 13)]  # plain sorting would put f10 after f1
    make_sequence(str(tmp_path), names)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # nothing to report
        samples = find_folder_samples(str(tmp_path))
    expected = [(f"f{i}.png", f"f{i + 1}.png") for i in range(1, 12)]
    got = [(os.path.basename(s.paths[0]), os.path.basename(s.paths[2])) for s in samples]
    assert got == expected
    s = samples[0]
    assert s.paths == tuple(str(tmp_path / side / f) for f in ("f1.png", "f2.png") for side in ("left", "right"))
    assert sorted(["a10", "a9", "a010b"], key=natural_key) == ["a9", "a10", "a010b"]


def test_several_sequences_at_any_depth_never_pair_across_sequences(tmp_path):
    make_sequence(str(tmp_path / "drive_2"), ["0.jpg", "1.jpg", "2.jpg"], quality=95)
    make_sequence(str(tmp_path / "city" / "drive_10"), ["0.png", "1.png"])
    (tmp_path / "notes").mkdir()  # a folder without left/ and right/ is not a sequence
    os.symlink(tmp_path, tmp_path / "notes" / "loop")  # a link back up the tree is not followed twice
    (tmp_path / "drive_2" / "left" / "._0.jpg").write_bytes(b"macOS metadata, not a frame")
    samples = find_folder_samples(str(tmp_path))
    assert [s.name for s in samples] == ["city_drive_10_0", "drive_2_0", "drive_2_1"]
    assert samples.report.sequences == [os.path.join("city", "drive_10"), "drive_2"]


def test_missing_unreadable_and_resized_frames_are_reported_once_by_name_with_counts(tmp_path):
    names = [f"{i:04d}.png" for i in range(10)]
    make_sequence(str(tmp_path), names)
    os.remove(tmp_path / "right" / "0002.png")                          # samples 1, 2 lose it
    with open(tmp_path / "left" / "0005.png", "r+b") as f:              # truncated: samples 4, 5
        f.truncate(200)
    write_frame(str(tmp_path / "left" / "0008.png"), height=48, seed=7)  # left != right: 7, 8
    for side in ("left", "right"):                                      # 0009 is larger on both
        write_frame(str(tmp_path / side / "0009.png"), height=56, width=80, seed=9)
    with pytest.warns(FolderFrameWarning) as caught:
        samples = find_folder_samples(str(tmp_path))
    assert [s.name.split("_")[-1] for s in samples] == ["0000", "0003", "0006"]
    assert len(caught) == 1
    text = str(caught[0].message)
    assert "missing right frame: 1: " in text and "right/0002.png" in text
    assert "unreadable frame: 1: " in text and "0005.png" in text
    assert "left and right differ in size: 1: " in text and "0008.png" in text
    assert "6 sample(s) skipped" in text  # 9 pairs, 3 kept
    with pytest.raises(DataError, match="missing right frame"):
        find_folder_samples(str(tmp_path), strict=True)


def test_a_right_frame_that_differs_in_width_alone_is_reported(tmp_path):
    make_sequence(str(tmp_path), ["0.png", "1.png", "2.png", "3.png"])
    write_frame(str(tmp_path / "right" / "1.png"), width=80, seed=5)  # the height is the same, 40
    with pytest.warns(FolderFrameWarning) as caught:
        samples = find_folder_samples(str(tmp_path))
    assert [s.name.split("_")[-1] for s in samples] == ["2"]  # pairs (0, 1) and (1, 2) need frame 1
    assert len(caught) == 1
    assert "left and right differ in size: 1: " in str(caught[0].message)
    assert "1.png: left 72x40, right 80x40" in str(caught[0].message)


@pytest.mark.parametrize("sides", [("left",), ("left", "right")])
def test_a_dangling_symlink_for_a_frame_is_reported_as_one(tmp_path, sides):
    """A frame linked from elsewhere whose target was moved: reported as the link it is, not
    dropped from the sequence (both sides) nor taken for a frame that only one side has."""
    make_sequence(str(tmp_path / "seq"), ["0.png", "1.png", "3.png"])
    for side in sides:
        os.symlink(str(tmp_path / "gone" / f"{side}2.png"), str(tmp_path / "seq" / side / "2.png"))
    if sides == ("left",):
        write_frame(str(tmp_path / "seq" / "right" / "2.png"), seed=2)
    with pytest.warns(FolderFrameWarning) as caught:
        samples = find_folder_samples(str(tmp_path / "seq"))
    assert [s.name.split("_")[-1] for s in samples] == ["0"]  # (1, 2) and (2, 3) need frame 2
    assert samples.report.num_frames == 4
    text = str(caught[0].message)
    assert "unreadable frame: " in text and "missing" not in text, text
    assert f"left/2.png is a symbolic link to {tmp_path / 'gone' / 'left2.png'}, which does not exist" in text


def test_hidden_files_are_not_frames_and_raise_no_warning(tmp_path):
    make_sequence(str(tmp_path), ["0.png", "1.png"])
    # what macOS leaves beside copied files, on one side and on both; and a hidden real image
    (tmp_path / "left" / "._0.png").write_bytes(b"macOS metadata, not a frame")
    for side in ("left", "right"):
        (tmp_path / side / "._1.png").write_bytes(b"macOS metadata, not a frame")
        write_frame(str(tmp_path / side / ".2.png"), seed=3)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # nothing to report
        samples = find_folder_samples(str(tmp_path))
    assert [s.name for s in samples] == [f"{tmp_path.name}_0"]
    assert samples.report.num_frames == 2 and samples.report.problems == {}


def test_a_size_change_inside_a_sequence_skips_only_the_pair_across_it(tmp_path):
    make_sequence(str(tmp_path), ["0.png", "1.png", "2.png"])
    make_sequence(str(tmp_path), ["3.png", "4.png"], height=64, width=96)
    with pytest.warns(FolderFrameWarning, match=r"size change inside a sequence: 1: .*3\.png: 96x64 after 72x40"):
        samples = find_folder_samples(str(tmp_path))
    assert [s.name.split("_")[-1] for s in samples] == ["0", "1", "3"]


def test_damage_inside_a_complete_file_is_skipped_when_the_set_is_small(tmp_path):
    make_sequence(str(tmp_path), ["0.png", "1.png", "2.png", "3.png"])
    path = tmp_path / "left" / "1.png"
    data = bytearray(path.read_bytes())
    data[60:90] = bytes(30)  # inside the image data; signature, header and IEND intact
    path.write_bytes(bytes(data))
    with pytest.warns(FolderFrameWarning, match="unreadable frame: 1: cannot be decoded"):
        samples = find_folder_samples(str(tmp_path))
    assert [s.name.split("_")[-1] for s in samples] == ["2"]


def test_a_jpeg_padded_after_its_end_marker_is_a_complete_frame(tmp_path):
    make_sequence(str(tmp_path), ["0.jpg", "1.jpg"], quality=90)
    for side in ("left", "right"):  # some cameras and encoders pad after EOI (FF D9)
        with open(tmp_path / side / "1.jpg", "ab") as f:
            f.write(bytes(16))
    padded = str(tmp_path / "left" / "1.jpg")
    assert open(padded, "rb").read()[-18:-16] == b"\xff\xd9"
    assert tuple(image_header(padded)) == (40, 72, 8, 3, "jpeg")  # as written by write_frame
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # nothing to report
        samples = find_folder_samples(str(tmp_path))
    assert [s.name.split("_")[-1] for s in samples] == ["0"]
    # a copy cut before its end marker is still refused
    cut = tmp_path / "cut.jpg"
    cut.write_bytes(open(padded, "rb").read()[:-40])
    with pytest.raises(DataError, match="no JPEG end marker"):
        image_header(str(cut))


def test_no_frames_and_bad_roots_are_one_clear_error(tmp_path):
    (tmp_path / "left").mkdir()
    with pytest.raises(DataError, match="no stereo frames under"):
        find_folder_samples(str(tmp_path))
    with pytest.raises(DataError, match="dataset root not found"):
        find_folder_samples(str(tmp_path / "nowhere"))
    (tmp_path / "right").mkdir()
    write_frame(str(tmp_path / "left" / "0.png"))
    write_frame(str(tmp_path / "right" / "0.png"))
    with pytest.raises(DataError, match="no pair of consecutive stereo frames"):
        find_folder_samples(str(tmp_path))
    with pytest.raises(ConfigError, match="root is empty"):
        find_training_samples(Config().override({"data.dataset": "folders"}).data)


def test_jpeg_frames_decode_in_the_pipeline_as_opencv_reads_them(tmp_path):
    make_sequence(str(tmp_path), ["0.jpg", "1.jpeg"], quality=90)
    samples = find_folder_samples(str(tmp_path))
    for path in samples[0].paths:
        ours = pipeline.decode_image(tf.constant(path)).numpy().astype(int)
        reference = cv2.imread(path)[..., ::-1].astype(int)
        assert ours.shape == reference.shape == (40, 72, 3)
        # the accurate IDCT, as OpenCV: TF's default fast one is several grey levels off
        np.testing.assert_array_equal(ours, reference)


# ------------------------------------------------------------------ the synthetic world in both layouts
@pytest.fixture(scope="module")
def worlds(tmp_path_factory):
    root = tmp_path_factory.mktemp("layouts")
    kw = dict(scenes=2, size=(48, 96), seed=3, difficulty="easy", correspondences="none")
    kitti, folders = str(root / "kitti"), str(root / "folders")
    render_world(kitti, **kw)
    render_world(folders, layout="folders", **kw)
    return kitti, folders


def test_folders_layout_gives_the_samples_of_the_kitti_layout(worlds):
    kitti_root, folders_root = worlds
    kitti = find_multiview_samples(kitti_root, "training")
    folders = find_training_samples(Config().override(
        {"data.dataset": "folders", "data.root": folders_root}).data)
    assert not os.path.exists(os.path.join(folders_root, "data_scene_flow_multiview"))
    assert len(kitti) == len(folders) == 2 * 15
    for k, f in zip(kitti, folders):  # same order, same pairs: frames t, t+1 of one scene
        assert f.name == f"sequences_{k.scene}_{'00-08' if k.frame < 9 else '13-20'}_{k.frame:02d}"
        for a, b in zip(k.paths, f.paths):
            np.testing.assert_array_equal(cv2.imread(a), cv2.imread(b))
    # and the training stream built from them is the same, batch for batch
    config = Config().override({"data.crop_height": 32, "data.crop_width": 64, "train.batch_size": 2})
    streams = [iter(pipeline.train_dataset(s, config, seed=5)) for s in (kitti, folders)]
    for _ in range(3):
        a, b = (next(s) for s in streams)
        for key in a:
            np.testing.assert_array_equal(a[key].numpy(), b[key].numpy())


def read_metrics(run):
    with open(os.path.join(run, "metrics.jsonl"), encoding="utf-8") as f:
        return [json.loads(line) for line in f if '"step"' in line]


@pytest.mark.slow  # a long training / benchmark / conversion: CI's slow step
def test_both_stages_train_two_steps_on_a_folders_world(worlds, tmp_path):
    from flow2stereo_tf.cli import main
    from flow2stereo_tf.training.stage2.targets import is_complete, targets_path

    # Three samples (frames 00-03 of one sequence) keep the teacher targets cheap.
    world = tmp_path / "world"
    seq = os.path.join("sequences", "000000_00-08")
    for side in ("left", "right"):
        os.makedirs(world / seq / side)
        for t in range(4):
            shutil.copy(os.path.join(worlds[1], seq, side, f"{t:02d}.png"), world / seq / side)
    common = ["--set", "data.dataset=folders", "--set", f"data.root={world}", "--set", "train.steps=2",
              "--set", "train.log_every=1", "--set", "train.image_summary_every=0",
              "--set", "data.crop_height=32", "--set", "data.crop_width=64"]
    teacher = str(tmp_path / "teacher")
    assert main(["train", "--config", TINY_INI, "--out", teacher, "--no-progress", *common]) == 0
    logged = read_metrics(teacher)
    assert [m["step"] for m in logged] == [1, 2] and all(np.isfinite(m["loss"]) for m in logged)

    targets = str(tmp_path / "targets")
    stage2 = Config.from_ini(STAGE2_INI).override({
        "self_supervision.targets_dir": targets, "self_supervision.teacher_checkpoint": teacher,
        "train.batch_size": 1, "self_supervision.patch_height": 24, "self_supervision.patch_width": 48,
        "train.steps": 2})  # a 2-step recipe: its rate never decays, as the run's does not
    ini = str(tmp_path / "stage2.ini")
    stage2.to_ini(ini)
    assert main(["generate-targets", "--checkpoint", teacher, "--config", ini, "--no-progress", *common[:4]]) == 0
    names = [s.name for s in find_folder_samples(str(world))]
    assert names == ["sequences_000000_00-08_00", "sequences_000000_00-08_01", "sequences_000000_00-08_02"]
    assert all(is_complete(targets_path(targets, n)) for n in names)
    student = str(tmp_path / "student")
    assert main(["train", "--config", ini, "--out", student, "--no-progress", *common]) == 0
    logged = read_metrics(student)
    assert [m["step"] for m in logged] == [1, 2] and all(np.isfinite(m["loss"]) for m in logged)
