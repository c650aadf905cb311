"""KITTI discovery on tiny fake trees written here with plain OpenCV."""
import os
import warnings

import cv2
import numpy as np
import pytest

from flow2stereo_tf.config import Config
from flow2stereo_tf.data import datasets, kitti
from flow2stereo_tf.errors import ConfigError, DataError

H, W = 4, 6


def _png(path, array):
    os.makedirs(os.path.dirname(path), exist_ok=True)
    assert cv2.imwrite(str(path), array)


def _rgb(value):
    img = np.zeros((H, W, 3), np.uint8)
    img[..., 0] = value  # B in OpenCV order
    img[..., 2] = 255 - value
    return img


def make_multiview(split_dir, scenes=2, skip=(), cams=("image_2", "image_3")):
    """Scenes 000000.. with frames 00..20 in both cameras, minus ``skip`` = {(scene, cam, frame)}."""
    for s in range(scenes):
        for cam in cams:
            for t in range(21):
                if (s, cam, t) not in skip:
                    _png(os.path.join(split_dir, cam, f"{s:06d}_{t:02d}.png"), _rgb(10 * t + s))


def test_counts_and_frame_rule(tmp_path):
    make_multiview(tmp_path / "data_scene_flow_multiview" / "training", scenes=3)
    make_multiview(tmp_path / "data_scene_flow_multiview" / "testing", scenes=2)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a complete tree must not warn
        samples = kitti.find_multiview_samples(str(tmp_path))
    assert len(samples) == 5 * 15
    assert not samples.report.incomplete_scenes and not samples.report.skipped_samples
    frames = sorted({s.frame for s in samples})
    assert frames == [0, 1, 2, 3, 4, 5, 6, 7, 13, 14, 15, 16, 17, 18, 19]
    for s in samples:  # no sample touches frames 09-12
        assert not {s.frame, s.frame + 1} & {9, 10, 11, 12}
    train = kitti.find_multiview_samples(str(tmp_path), splits=("training",))
    assert len(train) == 45 and {s.split for s in train} == {"training"}
    s = next(x for x in train if x.scene == "000001" and x.frame == 13)
    base = str(tmp_path / "data_scene_flow_multiview" / "training")
    assert s.paths == (f"{base}/image_2/000001_13.png", f"{base}/image_3/000001_13.png",
                       f"{base}/image_2/000001_14.png", f"{base}/image_3/000001_14.png")
    assert s.dataset == "kitti2015" and len({x.name for x in samples}) == len(samples)


def test_2012_tree_both_trees_and_split_parent(tmp_path):
    make_multiview(tmp_path / "data_stereo_flow_multiview" / "training", scenes=1)
    make_multiview(tmp_path / "data_scene_flow_multiview" / "training", scenes=2)
    samples = kitti.find_multiview_samples(str(tmp_path), splits="training")
    assert sorted({s.dataset for s in samples}) == ["kitti2012", "kitti2015"]
    assert sum(s.dataset == "kitti2012" for s in samples) == 15
    # the split folder's parent itself, and two roots as a comma-separated string
    direct = kitti.find_multiview_samples(str(tmp_path / "data_stereo_flow_multiview"), splits="training")
    assert len(direct) == 15 and direct[0].dataset == "kitti2012"
    both = kitti.find_multiview_samples(
        f"{tmp_path / 'data_stereo_flow_multiview'},{tmp_path / 'data_scene_flow_multiview'}", "training")
    assert len(both) == 45


def touch_multiview(split_dir, scenes, cams=("image_2", "image_3")):
    """Empty frame files (discovery reads names only): a stand-in for a full-size tree."""
    for cam in cams:
        os.makedirs(os.path.join(split_dir, cam))
        for s in range(scenes):
            for t in range(21):
                open(os.path.join(split_dir, cam, f"{s:06d}_{t:02d}.png"), "wb").close()


def test_bare_2012_and_2015_trees_are_told_apart_by_content_and_keep_their_targets_apart(tmp_path):
    """Two bare trees (training/ directly inside, folder names that say nothing): 2012 by its
    colour folders colored_0/1, or by its 194 training scenes; 2015 by its 200."""
    from flow2stereo_tf.training.stage2.targets import targets_path
    touch_multiview(tmp_path / "a" / "training", scenes=2, cams=("colored_0", "colored_1"))
    touch_multiview(tmp_path / "b" / "training", scenes=200)
    touch_multiview(tmp_path / "c" / "training", scenes=194)
    samples = kitti.find_multiview_samples(f"{tmp_path / 'a'},{tmp_path / 'b'}", "training")
    by_dataset = {d: [s for s in samples if s.dataset == d] for d in ("kitti2012", "kitti2015")}
    assert (len(by_dataset["kitti2012"]), len(by_dataset["kitti2015"])) == (2 * 15, 200 * 15)
    assert {os.path.dirname(os.path.dirname(s.paths[0])) for s in by_dataset["kitti2012"]} == {
        str(tmp_path / "a" / "training")}
    # scene 000000, frame 00 is in both trees; its two samples have two names and two target files
    first = [s for s in samples if s.scene == "000000" and s.frame == 0]
    assert sorted(s.name for s in first) == ["kitti2012_training_000000_00", "kitti2015_training_000000_00"]
    assert len({targets_path("t", s.name) for s in samples}) == len(samples)
    (c,) = {s.dataset for s in kitti.find_multiview_samples(str(tmp_path / "c"), "training")}
    assert c == "kitti2012"


def test_one_tree_given_twice_or_an_unknown_tree_is_refused_in_one_line(tmp_path):
    touch_multiview(tmp_path / "b" / "training", scenes=200)
    with pytest.raises(DataError, match=r"kitti2015_training_000000_00 is in two roots") as info:
        kitti.find_multiview_samples([str(tmp_path / "b"), str(tmp_path / "b") + "/"], "training")
    assert "\n" not in str(info.value)
    touch_multiview(tmp_path / "partial" / "training", scenes=3)
    with pytest.raises(DataError, match="cannot tell whether .*partial is KITTI 2012 or 2015") as info:
        kitti.find_multiview_samples(str(tmp_path / "partial"), "training")
    assert "\n" not in str(info.value)
    # the KITTI folder name decides where the content does not; a contradiction is refused
    os.rename(tmp_path / "partial", tmp_path / "data_scene_flow_multiview")
    assert {s.dataset for s in kitti.find_multiview_samples(str(tmp_path), "training")} == {"kitti2015"}
    touch_multiview(tmp_path / "data_stereo_flow_multiview" / "training", scenes=200)  # the name, not the count
    assert {s.dataset for s in kitti.find_multiview_samples(
        str(tmp_path / "data_stereo_flow_multiview"), "training")} == {"kitti2012"}
    os.makedirs(tmp_path / "data_scene_flow_multiview" / "training" / "image_0")
    with pytest.raises(DataError, match="content is kitti2012's but the folder name is kitti2015's"):
        kitti.find_multiview_samples(str(tmp_path), "training")


def test_incomplete_scene_reported_not_silent(tmp_path):
    split = tmp_path / "data_scene_flow_multiview" / "training"
    # scene 1 lacks right frame 05 (kills samples 04 and 05) and left frame 11 (used by no sample)
    make_multiview(split, scenes=2, skip={(1, "image_3", 5), (1, "image_2", 11)})
    with pytest.warns(kitti.IncompleteSceneWarning, match="000001"):
        samples = kitti.find_multiview_samples(str(tmp_path), splits="training")
    assert len(samples) == 30 - 2
    rep = samples.report
    assert rep.incomplete_scenes == {
        "kitti2015/training/000001": ["image_3/000001_05.png", "image_2/000001_11.png"]}
    assert rep.skipped_samples == ["kitti2015_training_000001_04", "kitti2015_training_000001_05"]
    with pytest.raises(DataError, match="000001_05"):
        kitti.find_multiview_samples(str(tmp_path), splits="training", strict=True)


def test_missing_split_and_folders(tmp_path):
    make_multiview(tmp_path / "data_scene_flow_multiview" / "training", scenes=1)
    with pytest.warns(kitti.IncompleteSceneWarning, match="testing"):
        samples = kitti.find_multiview_samples(str(tmp_path))
    assert len(samples) == 15
    assert samples.report.missing_splits == [str(tmp_path / "data_scene_flow_multiview" / "testing")]
    with pytest.raises(DataError, match="none of the split folders.*testing"):
        kitti.find_multiview_samples(str(tmp_path), splits="testing")
    with pytest.raises(DataError, match="dataset root not found.*nowhere"):
        kitti.find_multiview_samples(str(tmp_path / "nowhere"))
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(DataError, match="data_scene_flow_multiview"):
        kitti.find_multiview_samples(str(empty))
    broken = tmp_path / "broken" / "training" / "image_2"
    broken.mkdir(parents=True)
    with pytest.raises(DataError, match="broken.*image_3"):
        kitti.find_multiview_samples(str(tmp_path / "broken"), splits="training")
    with pytest.raises(DataError, match="unknown split"):
        kitti.find_multiview_samples(str(tmp_path), splits="train")


# ----------------------------------------------------------------------------- evaluation
def _flow_png(path, u, v, valid):
    bgr = np.dstack([valid, v * 64 + 32768, u * 64 + 32768]).astype(np.uint16)
    _png(path, bgr)


def make_eval_2015(split_dir, scenes=2, gt=True):
    rng = np.random.default_rng(0)
    truth = {}
    for s in range(scenes):
        n = f"{s:06d}"
        for cam in ("image_2", "image_3"):
            for t in (10, 11):
                _png(os.path.join(split_dir, cam, f"{n}_{t}.png"), _rgb(t + s))
        if not gt:
            continue
        u = np.round(rng.uniform(-50, 50, (H, W)) * 64) / 64
        v = np.round(rng.uniform(-5, 5, (H, W)) * 64) / 64
        occ = rng.uniform(size=(H, W)) > 0.2
        noc = occ & (rng.uniform(size=(H, W)) > 0.3)
        _flow_png(os.path.join(split_dir, "flow_occ", f"{n}_10.png"), u, v, occ)
        _flow_png(os.path.join(split_dir, "flow_noc", f"{n}_10.png"), u, v, noc)
        d = np.where(occ, np.round(rng.uniform(1, 80, (H, W)) * 256), 0).astype(np.uint16)
        for k in ("0", "1"):
            _png(os.path.join(split_dir, f"disp_occ_{k}", f"{n}_10.png"), d)
            _png(os.path.join(split_dir, f"disp_noc_{k}", f"{n}_10.png"), np.where(noc, d, 0).astype(np.uint16))
        obj = np.zeros((H, W), np.uint8)
        obj[1:3, 2:4] = 2
        _png(os.path.join(split_dir, "obj_map", f"{n}_10.png"), obj)
        truth[n] = (u, v, occ, noc, d / 256.0, obj > 0)
    return truth


def test_eval_2015_and_synthetic_load(tmp_path):
    truth = make_eval_2015(tmp_path / "data_scene_flow" / "training", scenes=2)
    for dataset in ("kitti2015", "synthetic"):
        samples = datasets.eval_samples(str(tmp_path), dataset)
        assert [s.name for s in samples] == ["000000", "000001"]
    ex = samples[1].load()
    u, v, occ, noc, d, fg = truth["000001"]
    assert ex["image_1"].dtype == np.uint8 and ex["image_1"].shape == (H, W, 3)
    assert ex["image_1"][0, 0, 0] == 255 - 11 and ex["image_1"][0, 0, 2] == 11  # RGB
    assert ex["image_4"][0, 0, 2] == 12
    np.testing.assert_array_equal(ex["flow_gt"][..., 0][occ], u[occ])
    np.testing.assert_array_equal(ex["flow_gt"][..., 1][occ], v[occ])
    np.testing.assert_array_equal(ex["flow_valid_occ"], occ)
    np.testing.assert_array_equal(ex["flow_valid_noc"], noc)
    np.testing.assert_array_equal(ex["disp_gt"], d.astype(np.float32))
    np.testing.assert_array_equal(ex["disp_valid_noc"], noc)
    np.testing.assert_array_equal(ex["disp1_valid_occ"], occ)
    np.testing.assert_array_equal(ex["fg_mask"], fg)
    assert ex["flow_gt"].dtype == np.float32 and ex["disp_gt"].dtype == np.float32
    # the split folder's parent directly
    assert len(datasets.eval_samples(str(tmp_path / "data_scene_flow"), "kitti2015")) == 2


def test_eval_2012_layout(tmp_path):
    split = tmp_path / "data_stereo_flow" / "training"
    for cam in ("colored_0", "colored_1"):
        for t in (10, 11):
            _png(os.path.join(split, cam, f"000007_{t}.png"), _rgb(3))
    _flow_png(os.path.join(split, "flow_occ", "000007_10.png"), np.ones((H, W)), np.zeros((H, W)), np.ones((H, W)))
    _flow_png(os.path.join(split, "flow_noc", "000007_10.png"), np.ones((H, W)), np.zeros((H, W)), np.zeros((H, W)))
    for sub in ("disp_occ", "disp_noc"):
        _png(os.path.join(split, sub, "000007_10.png"), np.full((H, W), 512, np.uint16))
    (s,) = datasets.eval_samples(str(tmp_path), "kitti2012")
    ex = s.load()
    assert s.name == "000007"
    assert ex["disp1_gt"] is None and ex["fg_mask"] is None
    assert np.all(ex["disp_gt"] == 2.0) and ex["flow_valid_occ"].all() and not ex["flow_valid_noc"].any()
    np.testing.assert_array_equal(ex["flow_gt"][..., 0], 1.0)


def test_eval_errors_and_test_split(tmp_path):
    split = tmp_path / "data_scene_flow" / "training"
    make_eval_2015(split, scenes=2)
    os.remove(split / "disp_noc_1" / "000001_10.png")
    with pytest.raises(DataError, match="disp_noc_1/000001_10.png"):
        datasets.eval_samples(str(tmp_path), "kitti2015")
    for f in os.listdir(split / "obj_map"):
        os.remove(split / "obj_map" / f)
    os.rmdir(split / "obj_map")
    with pytest.raises(DataError, match="obj_map/ missing"):
        datasets.eval_samples(str(tmp_path), "kitti2015")
    with pytest.raises(DataError, match="no kitti2012 training folder"):
        datasets.eval_samples(str(tmp_path / "data_scene_flow" / "training"), "kitti2012")
    with pytest.raises(DataError, match=r"unknown dataset 'sintel' \(known: kitti2015, kitti2012, synthetic, kitti, folders\)"):
        datasets.eval_samples(str(tmp_path), "sintel")
    with pytest.raises(DataError, match="testing"):
        datasets.test_samples(str(tmp_path), "synthetic")
    make_eval_2015(tmp_path / "data_scene_flow" / "testing", scenes=3, gt=False)
    os.remove(tmp_path / "data_scene_flow" / "testing" / "image_3" / "000002_11.png")
    tests = datasets.test_samples(str(tmp_path), "kitti2015")
    assert len(tests) == 3
    ex = tests[2].load()
    assert ex["flow_gt"] is None and ex["image_4"] is None and ex["image_3"].shape == (H, W, 3)


def test_load_size_mismatch(tmp_path):
    split = tmp_path / "data_scene_flow" / "training"
    make_eval_2015(split, scenes=1)
    _png(os.path.join(split, "obj_map", "000000_10.png"), np.zeros((H + 1, W), np.uint8))
    with pytest.raises(DataError, match="fg_mask"):
        datasets.eval_samples(str(tmp_path), "kitti2015")[0].load()


# --------------------------------------------------------------------------- the registry
def test_synthetic_means_one_world_for_training_and_for_evaluation(tmp_path):
    """make-synthetic's world is trained on (its multi-view tree) and scored (its KITTI 2015
    tree) under the one name; a training-only name is refused by the evaluation, and back."""
    from flow2stereo_tf.data.synthetic import render_world
    render_world(str(tmp_path), scenes=2, size=(32, 64), seed=0, correspondences="none")
    config = Config().override({"data.dataset": "synthetic", "data.root": str(tmp_path),
                                "data.splits": "training"})
    train = datasets.find_training_samples(config.data)
    scored = datasets.eval_samples(str(tmp_path), "synthetic")
    assert len(train) >= 2 and len(scored) == 2
    assert all(os.sep + "data_scene_flow_multiview" + os.sep in s.paths[0] for s in train)
    with pytest.raises(DataError, match="trained on, not evaluated"):
        datasets.eval_samples(str(tmp_path), "kitti")
    with pytest.raises(ConfigError, match="has no training samples"):
        datasets.training_samples("kitti2015", str(tmp_path))


def test_registry_lists_each_dataset_once_with_what_it_has():
    assert datasets.dataset_names() == ("kitti2015", "kitti2012", "synthetic", "kitti", "folders")
    assert datasets.dataset_names(evaluation=True) == ("kitti2015", "kitti2012", "synthetic")
    assert datasets.dataset_names(ground_truth=True) == datasets.dataset_names(evaluation=True)
    assert datasets.dataset_names(ground_truth=False) == ()
    # training ([data] dataset) and evaluation read the one registry; "synthetic" is both
    assert datasets.dataset_names(training=True) == ("synthetic", "kitti", "folders")
    layouts = {n: datasets.get_dataset(n).submission for n in datasets.dataset_names(submission=True)}
    assert {n: (s.flow_folder, s.disparity_folder, s.zip_keeps_folder) for n, s in layouts.items()} == {
        "kitti2015": ("flow", "disp_0", True), "kitti2012": ("flow", "disp", False),
        "synthetic": ("flow", "disp_0", True)}
    assert datasets.get_dataset("kitti2012").eval_size == (384, 1280)
    assert datasets.get_dataset("synthetic").eval_size == (0, 0)


def test_a_new_dataset_is_one_registry_entry(tmp_path, monkeypatch, capsys):
    """One entry makes a dataset known to the commands; without ground truth it can be
    submitted (given a layout) but not scored."""
    from flow2stereo_tf.cli import build_parser
    found = []

    def find(root, split):
        found.append((root, split))
        return []

    entry = datasets.Dataset("toy", find, False, (0, 0), None, "a toy")
    monkeypatch.setitem(datasets.DATASETS, "toy", entry)
    assert "toy" in datasets.dataset_names(ground_truth=False)
    assert datasets.test_samples(str(tmp_path), "toy") == [] and found == [(str(tmp_path), "testing")]
    with pytest.raises(DataError, match="no ground truth"):
        datasets.eval_samples(str(tmp_path), "toy")
    parser = build_parser()
    args = parser.parse_args(["submit", "--dataset", "kitti2015", "--root", "r", "--checkpoint", "c",
                              "--out", "o"])
    assert args.dataset == "kitti2015"
    # eval offers the datasets with ground truth, submit those with a layout: not "toy".
    for command in (["eval"], ["submit", "--out", str(tmp_path)]):
        with pytest.raises(SystemExit):
            parser.parse_args(command + ["--dataset", "toy", "--root", "r", "--checkpoint", "c"])
        assert "invalid choice: 'toy'" in capsys.readouterr().err
    monkeypatch.setitem(datasets.DATASETS, "toy", datasets.Dataset(
        "toy", find, True, (0, 0), datasets.SubmissionLayout("f", "d", False), "a toy"))
    assert parser.parse_args(["eval", "--dataset", "toy", "--root", "r", "--checkpoint", "c"]).dataset == "toy"
    assert parser.parse_args(["submit", "--dataset", "toy", "--root", "r", "--checkpoint", "c",
                              "--out", "o"]).dataset == "toy"
