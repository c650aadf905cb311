"""Faults a user meets outside the model: damaged input files, damaged checkpoints, a full disk,
out-of-range config values.  Each test damages real files (or makes the write fail) and checks
the outcome against facts fixed by the test itself: the file it broke, the step it broke it at,
the weights it saved, the interval it wrote down, a run that never failed."""
import errno
import glob
import json
import math
import os
from types import SimpleNamespace

import cv2
import numpy as np
import pytest
import tensorflow as tf
from test_train import ToyTask, checkpoint_steps, checkpoint_value, read_metrics, run_toy, toy_config

from flow2stereo_tf import storage
from flow2stereo_tf.cli import main
from flow2stereo_tf.config import Config
from flow2stereo_tf.data import datasets, kitti, pipeline
from flow2stereo_tf.errors import CheckpointError, ConfigError, DataError
from flow2stereo_tf.networks import model_io
from flow2stereo_tf.training.loop import train
from flow2stereo_tf.training.stage2 import targets as teacher_targets
from flow2stereo_tf.views import PAIRS

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
STEP = "step/.ATTRIBUTES/VARIABLE_VALUE"


# ------------------------------------------------------------------ helpers
def write_random_png(path, rng, size=(64, 128)):
    os.makedirs(os.path.dirname(path), exist_ok=True)
    cv2.imwrite(path, rng.integers(0, 256, (*size, 3), dtype=np.uint8))


def truncate(path):
    """Keep the first half: the header is valid, the IDAT data and IEND are gone."""
    data = open(path, "rb").read()
    open(path, "wb").write(data[:len(data) // 2])


def corrupt_inside(path):
    """Flip bytes in the middle, keeping the size, the header and the IEND trailer."""
    data = bytearray(open(path, "rb").read())
    for i in range(len(data) // 3, len(data) // 3 + 64):
        data[i] ^= 0xFF
    open(path, "wb").write(bytes(data))


def multiview_world(root, rng, frames=4):
    for cam in ("image_2", "image_3"):
        for t in range(frames):
            write_random_png(os.path.join(root, "data_scene_flow_multiview", "training", cam,
                                          f"000000_{t:02d}.png"), rng)
    return root


def strict_json(line):
    def refuse(name):
        raise ValueError(f"non-standard JSON constant {name}")
    return json.loads(line, parse_constant=refuse)


# ------------------------------------------------------------------ 1. damaged input files
@pytest.fixture
def samples(tmp_path, rng):
    root = multiview_world(str(tmp_path / "world"), rng)
    with pytest.warns(kitti.IncompleteSceneWarning):
        found = kitti.find_multiview_samples(root, "training")
    return found


def test_a_truncated_training_png_is_refused_up_front_naming_it(samples, monkeypatch):
    monkeypatch.setattr(pipeline, "FULL_DECODE_MAX_FILES", 0)  # even for a large set
    bad = samples[1].paths[2]
    truncate(bad)
    with pytest.raises(DataError, match="truncated") as info:
        pipeline.check_training_images(samples, 64, 128)
    assert bad in str(info.value)


def test_damage_inside_a_complete_png_is_found_up_front_only_in_a_small_set(samples, monkeypatch):
    bad = samples[1].paths[3]
    corrupt_inside(bad)
    with pytest.raises(DataError) as info:
        pipeline.check_training_images(samples, 64, 128)
    assert bad in str(info.value)
    monkeypatch.setattr(pipeline, "FULL_DECODE_MAX_FILES", 0)
    pipeline.check_training_images(samples, 64, 128)  # a large set: left to the loop
    assert bad in pipeline.find_unreadable_image(samples)


@pytest.mark.slow  # a long training / benchmark / conversion: CI's slow step
def test_train_on_a_damaged_image_saves_the_steps_done_and_exits_2(tmp_path, rng, monkeypatch, capsys):
    monkeypatch.setattr(pipeline, "FULL_DECODE_MAX_FILES", 0)
    root = multiview_world(str(tmp_path / "world"), rng)
    with pytest.warns(kitti.IncompleteSceneWarning):
        found = kitti.find_multiview_samples(root, "training")
    bad = next(p for p in found[1].paths if p not in found[0].paths)  # read at step 2 only
    corrupt_inside(bad)
    out = str(tmp_path / "run")
    sets = ["train.steps=3", "train.checkpoint_every=0", "train.log_every=1",
            "train.image_summary_every=0", "data.shuffle_buffer=0", "data.parallel_calls=1",
            "data.flip_horizontal=0", "data.flip_vertical=0", f"data.root={root}"]
    argv = ["train", "--no-progress", "--config", os.path.join(REPO, "configs", "synthetic_tiny.ini"),
            "--out", out] + [a for s in sets for a in ("--set", s)]
    with pytest.warns(kitti.IncompleteSceneWarning):
        assert main(argv) == 2
    errors = [ln for ln in capsys.readouterr().err.splitlines() if "error:" in ln]
    assert len(errors) == 1 and bad in errors[0] and "ckpt-1" in errors[0], errors
    assert checkpoint_steps(out) == [1]
    assert checkpoint_value(os.path.join(out, "checkpoints", "ckpt-1"), STEP) == 1
    assert storage.checkpoint_damage(os.path.join(out, "checkpoints", "ckpt-1")) is None
    assert [r["step"] for r in read_metrics(out)] == [1]


def _eval_tree(root, rng):
    folder = os.path.join(root, "data_stereo_flow", "training")
    for sub in ("colored_0", "colored_1"):
        for frame in (10, 11):
            write_random_png(os.path.join(folder, sub, f"000000_{frame}.png"), rng)
    from flow2stereo_tf.data import io
    for sub in ("flow_occ", "flow_noc"):
        os.makedirs(os.path.join(folder, sub))
        io.write_flow_png(os.path.join(folder, sub, "000000_10.png"), np.zeros((64, 128, 2)))
    for sub in ("disp_occ", "disp_noc"):
        os.makedirs(os.path.join(folder, sub))
        io.write_disp_png(os.path.join(folder, sub, "000000_10.png"), np.ones((64, 128)))
    return folder


def test_a_damaged_evaluation_file_is_named(tmp_path, rng):
    folder = _eval_tree(str(tmp_path), rng)
    assert datasets.eval_samples(str(tmp_path), "kitti2012")[0].load()["disp_gt"].shape == (64, 128)
    inside = os.path.join(folder, "colored_0", "000000_11.png")
    corrupt_inside(inside)
    with pytest.raises(DataError, match="could not be decoded") as info:
        datasets.eval_samples(str(tmp_path), "kitti2012")[0].load()
    assert inside in str(info.value)
    cut = os.path.join(folder, "flow_noc", "000000_10.png")
    truncate(cut)
    with pytest.raises(DataError, match="truncated") as info:  # up front, when listing
        datasets.eval_samples(str(tmp_path), "kitti2012")
    assert cut in str(info.value)


def _targets_files(folder, names, rng):
    for name in names:
        flows = {p: rng.normal(size=(64, 128, 2)) for p in PAIRS}
        masks = {p: rng.random((64, 128)) > 0.5 for p in PAIRS}
        teacher_targets.write_targets_file(teacher_targets.targets_path(folder, name), flows, masks)


def test_damaged_targets_files_are_named(samples, tmp_path, rng, monkeypatch):
    folder = str(tmp_path / "targets")
    _targets_files(folder, [s.name for s in samples], rng)
    teacher_targets.check_targets(samples, folder)
    inside = teacher_targets.targets_path(folder, samples[1].name)
    corrupt_inside(inside)
    with pytest.raises(DataError) as info:
        teacher_targets.check_targets(samples, folder)
    assert inside in str(info.value)
    monkeypatch.setattr(teacher_targets, "FULL_READ_MAX_SAMPLES", 0)
    teacher_targets.check_targets(samples, folder)  # a large set: left to the loop, which asks the task
    from flow2stereo_tf.training.stage2.task import StudentTask
    cfg = Config().override({"train.stage": 2, "self_supervision.targets_dir": folder})
    assert inside in StudentTask(cfg, samples=samples).find_unreadable_input()
    truncate(teacher_targets.targets_path(folder, samples[2].name))
    with pytest.raises(DataError, match=f"incomplete.*{samples[2].name}"):
        teacher_targets.check_targets(samples, folder)


class TargetsToyTask(ToyTask):
    """The toy task, whose example i also reads targets file i (as the student's pipeline does)."""

    def __init__(self, config, paths):
        super().__init__(config)
        self.paths = paths

    def dataset(self, seed, global_batch_size):
        paths = tf.data.Dataset.from_tensor_slices(self.paths).map(teacher_targets.tf_read_targets)
        pairs = tf.data.Dataset.zip(super().dataset(seed, 1).unbatch(), paths)
        ds = pairs.map(lambda ex, pm: {k: v + 0.0 * tf.reduce_sum(pm[0]) for k, v in ex.items()})
        return ds.batch(global_batch_size, drop_remainder=True)

    def find_unreadable_input(self):
        names = [SimpleNamespace(name=os.path.basename(p)[:-len(storage.TARGETS_SUFFIX)]) for p in self.paths]
        return teacher_targets.find_unreadable_targets(names, os.path.dirname(self.paths[0]))


def test_the_loop_saves_the_steps_done_and_names_a_targets_file_it_cannot_read(tmp_path, rng):
    folder = str(tmp_path / "targets")
    _targets_files(folder, ["a", "b", "c"], rng)
    paths = [teacher_targets.targets_path(folder, n) for n in ("a", "b", "c")]
    corrupt_inside(paths[2])
    cfg = toy_config(steps=5, checkpoint_every=0)
    with pytest.raises(DataError) as info:
        train(cfg, str(tmp_path / "run"), task=TargetsToyTask(cfg, paths), progress=False,
              log=lambda m: None)
    assert paths[2] in str(info.value) and "step 3" in str(info.value) and "ckpt-2" in str(info.value)
    assert checkpoint_steps(tmp_path / "run") == [2]


# ------------------------------------------------------------------ 2. damaged checkpoints
def test_resume_skips_a_truncated_newest_checkpoint_and_matches_a_run_that_never_failed(tmp_path):
    cfg = toy_config(steps=6)
    whole = run_toy(tmp_path / "whole", cfg)
    run_toy(tmp_path / "cut", toy_config(steps=4))
    ckpt = tmp_path / "cut" / "checkpoints"
    data = glob.glob(str(ckpt / "ckpt-4.data-*"))[0]
    open(data, "r+b").truncate(os.path.getsize(data) // 2)
    logs = []
    resumed = train(cfg, str(tmp_path / "cut"), task=ToyTask(cfg), progress=False, log=logs.append)
    assert resumed.start_step == 2 and resumed.final_step == 6
    assert any("ckpt-4 is damaged" in m for m in logs), logs
    assert os.path.isfile(data + ".damaged")  # set aside; ckpt-4 was then saved afresh
    assert checkpoint_steps(tmp_path / "cut")[-2:] == [4, 6]
    assert storage.checkpoint_damage(str(ckpt / "ckpt-4")) is None
    for name, _ in tf.train.list_variables(whole.last_checkpoint):
        if name.startswith("model/"):
            np.testing.assert_array_equal(checkpoint_value(resumed.last_checkpoint, name),
                                          checkpoint_value(whole.last_checkpoint, name))


def test_the_newest_checkpoint_is_the_highest_step_whatever_the_file_times(tmp_path):
    """A checkpoint copied or touched later (a restore from backup) is not newer than a later step."""
    run_toy(tmp_path, toy_config(steps=6, keep_checkpoints=5))  # ckpt-2, ckpt-4, ckpt-6
    folder = str(tmp_path / "checkpoints")
    hour_ago = os.path.getmtime(os.path.join(folder, "ckpt-6.index")) + 3600
    for name in os.listdir(folder):
        if name.startswith("ckpt-2."):
            os.utime(os.path.join(folder, name), (hour_ago, hour_ago))
    prefix, damaged = storage.newest_intact_checkpoint(folder)
    assert os.path.basename(prefix) == "ckpt-6" and damaged == []
    assert checkpoint_value(prefix, STEP) == 6


def test_a_failed_save_of_a_step_keeps_the_complete_checkpoint_of_that_step(tmp_path, monkeypatch):
    """A second save of step 2 (a rerun's final save) fails mid-write: the first ckpt-2 stays whole."""
    from flow2stereo_tf.training.recovery import save_checkpoint
    cfg = toy_config(steps=2)
    run_toy(tmp_path, cfg)
    folder = str(tmp_path / "checkpoints")
    before = {n: open(os.path.join(folder, n), "rb").read() for n in os.listdir(folder)
              if n.startswith("ckpt-2.")}
    task = ToyTask(cfg)
    model = task.build_model()
    ckpt = tf.train.Checkpoint(model=model, step=tf.Variable(2, dtype=tf.int64))
    manager = tf.train.CheckpointManager(ckpt, folder, max_to_keep=5, checkpoint_name="ckpt")
    assert manager.latest_checkpoint.endswith("ckpt-2")

    def failing_save(self, checkpoint_number=None, **kw):
        os.makedirs(os.path.join(self.directory, "ckpt-2_temp"))
        raise OSError(errno.EIO, "Input/output error")

    monkeypatch.setattr(tf.train.CheckpointManager, "save", failing_save)
    with pytest.raises(CheckpointError, match="Input/output error"):
        save_checkpoint(manager, 2, "ckpt")
    after = {n: open(os.path.join(folder, n), "rb").read() for n in os.listdir(folder)
             if n.startswith("ckpt-2.")}
    assert after == before and len(before) == 2  # .index and .data-00000-of-00001, unchanged
    assert not os.path.exists(os.path.join(folder, "ckpt-2_temp"))
    assert checkpoint_value(os.path.join(folder, "ckpt-2"), STEP) == 2


def test_load_model_falls_back_to_the_newest_intact_checkpoint_with_a_warning(tmp_path):
    model = model_io.build_model(Config())
    model([tf.zeros([1, 64, 128, 3]), tf.zeros([1, 64, 128, 3])])
    var = model.trainable_variables[0]
    manager = tf.train.CheckpointManager(tf.train.Checkpoint(model=model),
                                         str(tmp_path / "checkpoints"), max_to_keep=5)
    for value in (1.0, 2.0):
        var.assign(tf.fill(var.shape, value))
        manager.save()
    Config().to_ini(str(tmp_path / "config.ini"))
    data = glob.glob(str(tmp_path / "checkpoints" / "ckpt-2.data-*"))[0]
    open(data, "r+b").truncate(os.path.getsize(data) - 100)
    with pytest.warns(storage.DamagedCheckpointWarning, match="ckpt-2"):
        loaded = model_io.load_model(str(tmp_path))
    value = [v for v in loaded.trainable_variables if v.path == var.path][0]
    np.testing.assert_array_equal(value.numpy(), np.ones(var.shape))
    data1 = glob.glob(str(tmp_path / "checkpoints" / "ckpt-1.data-*"))[0]
    open(data1, "r+b").truncate(10)
    with pytest.raises(CheckpointError, match="every checkpoint"):
        model_io.load_model(str(tmp_path))


# ------------------------------------------------------------------ 3. disk full
@pytest.mark.parametrize("failure", [OSError(errno.ENOSPC, "No space left on device"),
                                     tf.errors.ResourceExhaustedError(None, None, "No space left")])
def test_disk_full_while_saving_removes_the_partial_checkpoint_and_keeps_the_previous(
        tmp_path, monkeypatch, failure):
    real_save = tf.train.CheckpointManager.save

    def failing_save(self, checkpoint_number=None, **kw):
        if checkpoint_number == 4:  # mid-write: TF's temp folder and a partial file exist
            temp = os.path.join(self.directory, "ckpt-4_temp")
            os.makedirs(temp)
            open(os.path.join(temp, "part-00000-of-00001.data-00000-of-00001"), "wb").write(b"x" * 99)
            open(os.path.join(self.directory, "ckpt-4.index"), "wb").write(b"y")
            raise failure
        return real_save(self, checkpoint_number=checkpoint_number, **kw)

    monkeypatch.setattr(tf.train.CheckpointManager, "save", failing_save)
    with pytest.raises(CheckpointError, match="disk full") as info:
        run_toy(tmp_path, toy_config(steps=6))
    folder = str(tmp_path / "checkpoints")
    assert folder in str(info.value) and "ckpt-2" in str(info.value) and "\n" not in str(info.value)
    assert sorted(os.listdir(folder)) == ["checkpoint", "ckpt-2.data-00000-of-00001", "ckpt-2.index"]
    assert tf.train.latest_checkpoint(folder).endswith("ckpt-2")
    monkeypatch.setattr(tf.train.CheckpointManager, "save", real_save)
    assert run_toy(tmp_path, toy_config(steps=6)).start_step == 2


# ------------------------------------------------------------------ 4. config ranges, strict JSON
@pytest.mark.parametrize("key, value, allowed", [
    ("train.learning_rate", "nan", "(0, inf)"), ("train.learning_rate", "inf", "(0, inf)"),
    ("train.learning_rate", "0", "(0, inf)"), ("train.learning_rate", "-1e-4", "(0, inf)"),
    ("train.batch_size", "-1", "[1, inf)"), ("train.batch_size", "0", "[1, inf)"),
    ("train.steps", "-1", "[0, inf)"), ("train.decay_steps", "0", "[1, inf)"),
    ("train.beta1", "1", "[0, 1)"), ("data.flip_horizontal", "1.5", "[0, 1]"),
    ("train.beta2", "1", "[0, 1)"), ("train.beta2", "-0.001", "[0, 1)"),
    ("loss.occ_alpha1", "-0.01", "[0, inf)"), ("loss.occ_alpha2", "-0.5", "[0, inf)"),
    ("loss.weight_triangle", "-0.1", "[0, inf)"), ("loss.weight_photometric", "nan", "[0, inf)"),
    ("self_supervision.noise_probability", "-0.5", "[0, 1]"), ("train.seed", "-1", "[0, "),
    ("self_supervision.scale_min", "0", "(0, 1]"), ("eval.height", "-64", "[0, inf)"),
])
def test_out_of_range_values_name_the_key_and_the_allowed_range(key, value, allowed):
    with pytest.raises(ConfigError) as info:
        Config().override({key: value}, source="--set")
    assert key in str(info.value) and allowed in str(info.value)


def test_non_numbers_for_ints_and_the_range_boundaries():
    with pytest.raises(ConfigError, match="batch_size"):  # was an OverflowError traceback
        Config().override({"train.batch_size": "inf"})
    cfg = Config().override({"data.flip_horizontal": "0", "data.flip_vertical": "1", "train.steps": "0",
                             "train.beta1": "0", "self_supervision.scale_min": "1"})
    assert (cfg.data.flip_vertical, cfg.train.steps, cfg.self_supervision.scale_min) == (1.0, 0, 1.0)
    with pytest.raises(ConfigError, match="scale_min.*scale_max"):
        Config().override({"self_supervision.scale_max": "0.4"})  # below the default scale_min 0.5
    for ini in glob.glob(os.path.join(REPO, "configs", "*.ini")):
        Config.from_ini(ini).validate(ini)


def test_a_rejected_config_is_not_written_into_the_run_folder(tmp_path, capsys):
    out = tmp_path / "run"
    argv = ["train", "--config", os.path.join(REPO, "configs", "synthetic_tiny.ini"), "--out", str(out),
            "--set", "train.learning_rate=nan", "--set", f"data.root={tmp_path}"]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "train.learning_rate" in err and len(err.splitlines()) == 1
    cfg = toy_config()
    cfg.train.batch_size = -2  # past override's checks
    with pytest.raises(ConfigError, match=r"train\.batch_size"):
        run_toy(out, cfg)
    assert not out.exists()


class NanTermTask(ToyTask):
    loss_names = ("l1", "l2", "extra")

    def per_example_losses(self, model, batch, phase, replica_batch_size):
        terms = super().per_example_losses(model, batch, phase, replica_batch_size)
        return dict(terms, extra=terms["l1"] * np.nan)  # logged, not part of the total


def test_metrics_jsonl_is_strict_json_with_null_for_a_non_finite_value(tmp_path):
    cfg = toy_config(steps=2)
    train(cfg, str(tmp_path), task=NanTermTask(cfg), progress=False, log=lambda m: None)
    with open(tmp_path / "metrics.jsonl", encoding="utf-8") as f:
        records = [strict_json(line) for line in f]
    assert [r["step"] for r in records] == [1, 2]
    assert all(r["extra"] is None and math.isfinite(r["loss"]) for r in records)
