"""What a new user runs into: reruns over another maker's results, SelFlow models, frames that
share a name, mislabelled JPEGs, a run folder that cannot be continued, swapped cameras, a comma
in a folder name, and inputs smaller than the crop.  Each is one line and exit 2 (or a warning),
never a silent wrong answer; the expected values are facts the tests set up themselves.
"""
import os

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")

import importlib  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import warnings  # noqa: E402
from types import SimpleNamespace  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
import tensorflow as tf  # noqa: E402
from test_predict_files import KnownFlow, run_sequences, write_sequence  # noqa: E402
from test_train import ToyTask, run_toy, toy_config  # noqa: E402

from flow2stereo_tf.cli import main  # noqa: E402
from flow2stereo_tf.config import Config  # noqa: E402
from flow2stereo_tf.data.io import read_flo, read_image  # noqa: E402
from flow2stereo_tf.errors import ConfigError, DataError  # noqa: E402
from flow2stereo_tf.serving import predict_files  # noqa: E402
from flow2stereo_tf.training.loop import train  # noqa: E402

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TINY_INI = os.path.join(REPO, "configs", "synthetic_tiny.ini")
H, W = 64, 192


# ------------------------------------------------------------------ helpers
def textured(seed, size=(H, W)):
    image = np.random.default_rng(seed).integers(0, 256, (*size, 3), dtype=np.uint8)
    return cv2.GaussianBlur(image, (0, 0), 2)


def write_video(folder, frames=3, size=(H, W), names=None):
    """left/ and right/ frames ``00.png`` ... (or ``names``) of smooth random textures."""
    for t, name in enumerate(names or [f"{t:02d}.png" for t in range(frames)]):
        for side in ("left", "right"):
            os.makedirs(os.path.join(folder, side), exist_ok=True)
            cv2.imwrite(os.path.join(folder, side, name), textured(2 * t + (side == "right"), size))
    return str(folder)


def one_error(capsys, command, *names):
    """The one ``flow2stereo CMD: error:`` line of the last command, naming each of ``names``."""
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.startswith("flow2stereo ")]
    assert "Traceback" not in err and len(lines) == 1, err
    assert lines[0].startswith(f"flow2stereo {command}: error: "), lines[0]
    for name in names:
        assert str(name) in lines[0], f"{name!r} not in: {lines[0]}"
    return lines[0]


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    """Two 2-frame models with different weights, and a SelFlow (3-frame) model folder."""
    from flow2stereo_tf.networks.model_io import build_model, save_model
    from flow2stereo_tf.networks.pwc_net import SelFlowNet

    root = tmp_path_factory.mktemp("models")
    out = {}
    for name, seed in (("a", 0), ("b", 1)):
        tf.keras.utils.set_random_seed(seed)
        model = build_model(Config())
        model([tf.zeros([1, 64, 64, 3])] * 2)
        out[name] = save_model(model, Config(), str(root / name))
    selflow = SelFlowNet()
    selflow([tf.zeros([1, 64, 64, 3])] * 3)
    out["selflow"] = save_model(selflow, Config(), str(root / "selflow"))
    return out


def predict_argv(video, model, out, *extra):
    return ["predict", video, "--checkpoint", model, "--out", str(out), "--no-progress",
            "--precision", "float32", *extra]


def targets_argv(model, root, out, *extra):
    return ["generate-targets", "--checkpoint", model, "--config", TINY_INI, "--set", "data.dataset=folders",
            "--set", f"data.root={root}", "--out", str(out), "--no-progress", *extra]


# ------------------------------------------------------------------ reruns keep only their own maker's results
def test_predict_keeps_only_frames_of_the_same_model_and_settings(models, tmp_path, capsys):
    from flow2stereo_tf.networks.model_io import load_model
    from flow2stereo_tf.serving.predict import predict_flow
    video = write_video(tmp_path / "video")
    out = tmp_path / "out"
    assert main(predict_argv(video, models["a"], out)) == 0
    capsys.readouterr()
    assert main(predict_argv(video, models["a"], out)) == 0
    assert "all 3 frame(s) already complete" in capsys.readouterr().out
    assert main(predict_argv(video, models["b"], out)) == 2
    one_error(capsys, "predict", models["a"], models["b"], "--overwrite")
    assert main(predict_argv(video, models["a"], out, "--height", "64", "--width", "192")) == 2
    one_error(capsys, "predict", "at 64x192")
    assert main(predict_argv(video, models["b"], out, "--overwrite")) == 0
    capsys.readouterr()
    expected = predict_flow(load_model(models["b"]), read_image(os.path.join(video, "left", "00.png")),
                            read_image(os.path.join(video, "left", "01.png")))
    np.testing.assert_allclose(read_flo(str(out / "flow" / "00.flo")), expected, atol=1e-3)
    os.remove(out / "predict.json")  # frames that no record names: made by who knows what
    assert main(predict_argv(video, models["b"], out)) == 2
    one_error(capsys, "predict", "unrecorded")


def test_frames_predicted_from_a_frame_overwritten_since_are_not_taken_for_complete(models, tmp_path, capsys):
    import shutil
    video = write_video(tmp_path / "video")
    out = tmp_path / "out"
    assert main(predict_argv(video, models["a"], out)) == 0
    moved = str(tmp_path / "moved")
    shutil.move(video, moved)  # the same frames elsewhere: still complete
    capsys.readouterr()
    assert main(predict_argv(moved, models["a"], out)) == 0
    assert "all 3 frame(s) already complete" in capsys.readouterr().out
    for side in ("left", "right"):  # a frame added since is no other input: it is computed
        cv2.imwrite(os.path.join(moved, side, "03.png"), textured(7 + (side == "right")))
    assert main(predict_argv(moved, models["a"], out)) == 0
    assert (out / "flow" / "02.flo").exists() and (out / "disparity" / "03.png").exists()
    frame = os.path.join(moved, "left", "01.png")
    cv2.imwrite(frame, textured(99))  # the same name and size, another picture
    assert main(predict_argv(moved, models["a"], out)) == 2
    one_error(capsys, "predict", "made from other inputs", frame, "--overwrite")
    assert main(predict_argv(moved, models["a"], out, "--overwrite")) == 0


def test_a_pair_predicted_into_a_folder_another_model_filled_is_refused_or_replaced_whole(models, tmp_path,
                                                                                          capsys):
    """``predict l.png r.png --stereo`` with model a, then ``predict l.png r.png`` with model b into
    the same --out: refused naming both; with --overwrite, a's disparity goes with a's flow."""
    video = write_video(tmp_path / "video", frames=2)
    left, right = (os.path.join(video, side, "00.png") for side in ("left", "right"))
    out = tmp_path / "out"
    pair = ["predict", left, right, "--out", str(out), "--precision", "float32"]
    assert main(pair + ["--checkpoint", models["a"], "--stereo"]) == 0
    assert main(pair + ["--checkpoint", models["a"], "--stereo"]) == 0  # the same again: fine
    capsys.readouterr()
    assert main(pair + ["--checkpoint", models["b"]]) == 2
    one_error(capsys, "predict", models["a"], models["b"], "a stereo pair", "a flow pair", "--overwrite")
    assert (out / "disparity.png").exists()
    assert main(pair + ["--checkpoint", models["a"]]) == 2  # a flow pair where a stereo pair was
    capsys.readouterr()
    assert main(pair + ["--checkpoint", models["b"], "--overwrite"]) == 0
    assert sorted(os.listdir(out)) == ["flow.flo", "flow.png", "flow_color.png", "predict.json", "predict.lock"]
    from flow2stereo_tf.storage.identity import model_identity
    record = json.loads((out / "predict.json").read_text())
    assert record["model"]["sha256"] == model_identity(models["b"])["sha256"]
    assert [i["path"] for i in record["inputs"]] == [left, right]


@pytest.mark.slow  # a long training / benchmark / conversion: CI's slow step
def test_teacher_targets_name_their_teacher_and_size_and_stage_2_refuses_another_teacher(models, tmp_path,
                                                                                          capsys):
    from flow2stereo_tf.storage.identity import model_identity
    from flow2stereo_tf.training.stage2.targets import read_meta, targets_path
    video = write_video(tmp_path / "video", frames=2)  # one sample: 00 and 01
    out = tmp_path / "targets"
    target = targets_path(str(out), "video_00")
    assert main(targets_argv(models["a"], video, out)) == 0
    assert read_meta(target)["made_by"]["model"]["sha256"] == model_identity(models["a"])["sha256"]
    capsys.readouterr()
    assert main(targets_argv(models["b"], video, out)) == 2
    one_error(capsys, "generate-targets", models["a"], models["b"], "--overwrite")
    assert main(targets_argv(models["b"], video, out, "--overwrite")) == 0
    meta = read_meta(target)
    assert meta["made_by"]["model"]["sha256"] == model_identity(models["b"])["sha256"]
    assert meta["made_by"]["model"]["step"] is None and (meta["height"], meta["width"]) == (H, W)
    # the frames rendered again at another size: the old targets no longer fit, and are redone
    write_video(tmp_path / "video", frames=2, size=(H, 256))
    capsys.readouterr()
    assert main(targets_argv(models["b"], video, out)) == 0
    assert "wrote 1, skipped 0" in capsys.readouterr().out
    assert (read_meta(target)["height"], read_meta(target)["width"]) == (H, 256)
    # stage 2 on b's targets with a as the teacher: refused before anything is built or written
    run = tmp_path / "student"
    assert main(["train", "--config", TINY_INI, "--out", str(run), "--no-progress",
                 "--set", "train.stage=2", "--set", "data.dataset=folders", "--set", f"data.root={video}",
                 "--set", f"self_supervision.teacher_checkpoint={models['a']}",
                 "--set", f"self_supervision.targets_dir={out}"]) == 2
    one_error(capsys, "train", models["a"], models["b"])
    assert not run.exists()


def test_the_stage_2_tool_refuses_a_cached_result_of_another_teacher_under_the_same_name(models, tmp_path,
                                                                                         monkeypatch):
    tool = importlib.import_module("tools.stage2_variants")
    metrics = {"flow": {k: 1.0 for k in tool.REPORTED["flow"]},
               "stereo": {k: 1.0 for k in tool.REPORTED["stereo"]}, "occlusion_split": {}}
    trained = []
    monkeypatch.setattr(tool, "eval_samples", lambda root, dataset: [])
    monkeypatch.setattr(tool, "evaluated", lambda run, *a: dict(metrics))
    monkeypatch.setattr(tool, "teacher_targets", lambda *a, **k: None)
    monkeypatch.setattr(tool, "find_multiview_samples", lambda root, splits: [None])
    monkeypatch.setattr(tool, "patch_bins", lambda *a: {})
    monkeypatch.setattr(tool, "sample_size", lambda sample: (1, 1))
    monkeypatch.setattr(tool, "train_run",
                        lambda cfg, run, log=None: trained.append(run) or SimpleNamespace(metrics=[]))
    monkeypatch.setattr(tool, "student_config",
                        lambda *a, **k: SimpleNamespace(train=SimpleNamespace(learning_rate=1e-4,
                                                                               init_checkpoint="")))
    argv = ["--world", str(tmp_path), "--out", str(tmp_path / "out"), "--variants", "v3", "--seeds", "0",
            "--steps", "4"]
    tool.main(["--teacher", f"L_p={models['a']}", *argv])
    with open(tmp_path / "out" / "stage2_variants.json", encoding="utf-8") as f:
        record = json.load(f)
    assert record["teachers"][0]["maker"]["path"] == models["a"]
    assert record["students"][0]["maker"]["path"] == models["a"]
    with pytest.raises(DataError, match="teacher_L_p.json was made from .*/a .*, not from .*/b "):
        tool.main(["--teacher", f"L_p={models['b']}", *argv])
    assert len(trained) == 1


# ------------------------------------------------------------------ SelFlow models
@pytest.mark.parametrize("form", ["predict-pair", "predict-folder", "eval", "generate-targets"])
def test_a_selflow_model_is_refused_in_one_line(form, models, tmp_path, capsys):
    video = write_video(tmp_path / "video", frames=2)
    left = os.path.join(video, "left")
    argv = {"predict-pair": ["predict", os.path.join(left, "00.png"), os.path.join(left, "01.png"),
                             "--checkpoint", models["selflow"], "--out", str(tmp_path / "out")],
            "predict-folder": predict_argv(video, models["selflow"], tmp_path / "out"),
            "generate-targets": targets_argv(models["selflow"], video, tmp_path / "out")}.get(form)
    if form == "eval":
        from flow2stereo_tf.data.synthetic import render_world
        world = str(tmp_path / "world")
        render_world(world, scenes=1, size=(64, 128), seed=0, difficulty="easy", correspondences="none")
        argv = ["eval", "--dataset", "synthetic", "--root", world, "--checkpoint", models["selflow"],
                "--out", str(tmp_path / "out"), "--no-progress"]
    assert main(argv) == 2
    one_error(capsys, argv[0], models["selflow"], "SelFlow", "3-frame")


# ------------------------------------------------------------------ frame names and formats
def test_frames_that_share_a_stem_are_refused_naming_the_frames(tmp_path, capsys):
    from flow2stereo_tf.data.stereo_folders import find_folder_samples
    video = write_video(tmp_path / "video", names=["00.jpg", "00.png", "01.png"])
    assert main(predict_argv(video, "unused", tmp_path / "out")) == 2
    line = one_error(capsys, "predict", os.path.join("left", "00.jpg"), os.path.join("left", "00.png"))
    assert "sequence folder" not in line
    assert not (tmp_path / "out").exists()
    with pytest.raises(DataError, match=r"left/00\.jpg and .*left/00\.png") as info:
        find_folder_samples(video)
    assert "sequence folder" not in str(info.value)


def test_a_jpeg_named_png_is_read_by_its_content_alike_in_training_and_predict(tmp_path):
    from flow2stereo_tf.data.pipeline import decode_image
    from flow2stereo_tf.data.stereo_folders import FolderFrameWarning, find_folder_samples
    video = write_video(tmp_path / "video", frames=3)
    jpeg = textured(7)
    ok, data = cv2.imencode(".jpg", jpeg)
    misnamed = os.path.join(video, "left", "01.png")
    with open(misnamed, "wb") as f:
        f.write(data.tobytes())
    expected = cv2.imdecode(data, cv2.IMREAD_COLOR)[..., ::-1]  # what OpenCV makes of the JPEG
    np.testing.assert_array_equal(read_image(misnamed), expected)
    np.testing.assert_array_equal(decode_image(tf.constant(misnamed)).numpy(), expected)
    for listing in (lambda: find_folder_samples(video),
                    lambda: predict_files.prepare_sequences([video], str(tmp_path / "out"))):
        with pytest.warns(FolderFrameWarning, match=r"read by their content: .*01\.png \(a JPEG\)"):
            listing()
    with pytest.warns(FolderFrameWarning):
        result = run_sequences([video], str(tmp_path / "out"), model=KnownFlow())
    assert result["problems"] == [] and result["written"] == 3


# ------------------------------------------------------------------ a run folder that cannot be continued
def test_fewer_steps_than_the_run_has_done_is_refused_and_changes_nothing(tmp_path):
    run_toy(tmp_path, toy_config(steps=8))
    kept = {n: (tmp_path / n).read_bytes() for n in ("config.ini", "compute.json")}
    config = toy_config(steps=3)
    with pytest.raises(ConfigError, match=r"at step 8, past \[train\] steps = 3") as info:
        run_toy(tmp_path, config)
    assert "\n" not in str(info.value)
    assert {n: (tmp_path / n).read_bytes() for n in kept} == kept


RUN_RECORDS = ("config.ini", "compute.json", "train_result.json")


def run_records(out):
    """The bytes and mtimes of what says how a run folder's checkpoints were trained."""
    return {n: ((out / n).read_bytes(), os.stat(out / n).st_mtime_ns) for n in RUN_RECORDS}


def checkpoints_of(out):
    return sorted(n for n in os.listdir(out / "checkpoints") if n.endswith(".index"))


@pytest.mark.parametrize("steps", [4, 8])  # nothing left to train, or a resume
def test_another_config_over_a_run_is_refused_naming_the_keys_and_changes_nothing(steps, tmp_path):
    run_toy(tmp_path, toy_config(steps=4))
    kept, ckpts = run_records(tmp_path), checkpoints_of(tmp_path)
    other = toy_config(steps=steps, learning_rate=0.5, seed=3)
    with pytest.raises(ConfigError, match=r"trained to step 4 with other settings \(train\.learning_rate: "
                                          r"0\.01 -> 0\.5; train\.seed: 0 -> 3\)") as info:
        run_toy(tmp_path, other)
    assert "\n" not in str(info.value) and "steps" not in str(info.value).split("(")[1].split(")")[0]
    assert run_records(tmp_path) == kept and checkpoints_of(tmp_path) == ckpts


def test_a_finished_run_rerun_with_nothing_to_train_rewrites_nothing(tmp_path):
    run_toy(tmp_path, toy_config(steps=4))
    kept = run_records(tmp_path)
    logs = []
    for config in (toy_config(steps=4), toy_config(steps=4, log_every=3, checkpoint_every=4)):
        result = train(config, str(tmp_path), task=ToyTask(config), progress=False, log=logs.append)
        assert (result.start_step, result.final_step) == (4, 4)
        assert result.last_checkpoint == str(tmp_path / "checkpoints" / "ckpt-4")
    assert logs.count("nothing to do: the run is at step 4 >= [train] steps = 4") == 2
    assert run_records(tmp_path) == kept  # config.ini still says how ckpt-4 was trained


def test_resuming_after_editing_the_runs_config_ini_is_refused_naming_the_key(tmp_path):
    """As a user would: the run's own config.ini edited (lr 1e-2 -> 0.5, steps 4 -> 8), then
    ``flow2stereo train --out RUN``, which reads that file."""
    from flow2stereo_tf.cli.train import resolve_config
    run_toy(tmp_path, toy_config(steps=4))
    ini = tmp_path / "config.ini"
    edited = ini.read_text().replace("learning_rate = 0.01\n", "learning_rate = 0.5\n")
    ini.write_text(edited.replace("\nsteps = 4\n", "\nsteps = 8\n"))
    kept, ckpts = run_records(tmp_path), checkpoints_of(tmp_path)
    config = resolve_config(None, str(tmp_path), [], None)
    assert (config.train.learning_rate, config.train.steps) == (0.5, 8)
    with pytest.raises(ConfigError, match=r"trained to step 4 with other settings \(train\.learning_rate: "
                                          r"0\.01 -> 0\.5\)"):
        run_toy(tmp_path, config)
    assert run_records(tmp_path) == kept and checkpoints_of(tmp_path) == ckpts


def test_a_resume_may_change_the_runs_length_and_logging_and_records_them(tmp_path):
    run_toy(tmp_path, toy_config(steps=4))
    longer = toy_config(steps=6, log_every=2, keep_checkpoints=3)
    result = run_toy(tmp_path, longer)
    assert (result.start_step, result.final_step) == (4, 6)
    saved = Config.from_ini(str(tmp_path / "config.ini"))
    assert (saved.train.steps, saved.train.log_every, saved.train.keep_checkpoints) == (6, 2, 3)
    recorded = json.loads((tmp_path / "compute.json").read_text())["config"]["train"]
    assert (recorded["steps"], recorded["log_every"], recorded["learning_rate"]) == (6, 2, 0.01)


def test_a_stage_2_config_is_refused_in_a_stage_1_run_folder(tmp_path):
    run_toy(tmp_path, toy_config(steps=2))
    kept = (tmp_path / "config.ini").read_bytes()
    student = toy_config(steps=4).override({"train.stage": 2})
    with pytest.raises(ConfigError, match=r"holds a stage-1 \(teacher\) run at step 2; a stage-2"):
        run_toy(tmp_path, student)
    assert (tmp_path / "config.ini").read_bytes() == kept


def test_an_init_checkpoint_of_another_architecture_leaves_no_run_folder_behind(models, tmp_path, capsys):
    video = write_video(tmp_path / "video", frames=2)
    run = tmp_path / "run"
    argv = ["train", "--config", TINY_INI, "--out", str(run), "--no-progress", "--set", "data.dataset=folders",
            "--set", f"data.root={video}", "--set", f"train.init_checkpoint={models['selflow']}"]
    for _ in range(2):  # and a rerun says the same, not "give --config"
        assert main(argv) == 2
        one_error(capsys, "train", models["selflow"], "SelFlowNet")
        assert not run.exists()


def test_a_frame_smaller_than_the_crop_is_refused_before_the_model_and_the_run_folder(tmp_path, capsys,
                                                                                     monkeypatch):
    from flow2stereo_tf.training.tasks.teacher import TeacherTask

    def refuse(self):
        raise AssertionError("the model was built although the frames are smaller than the crop")

    monkeypatch.setattr(TeacherTask, "build_model", refuse)
    video = write_video(tmp_path / "video", frames=2, size=(48, 96))
    run = tmp_path / "run"
    assert main(["train", "--config", TINY_INI, "--out", str(run), "--no-progress",
                 "--set", "data.dataset=folders", "--set", f"data.root={video}"]) == 2
    one_error(capsys, "train", "smaller than the 128x64 crop", "00.png")
    assert not run.exists()


# ------------------------------------------------------------------ predict's report
def test_predict_counts_frames_by_what_they_got_and_reports_a_problem_once(tmp_path, capsys):
    from flow2stereo_tf.cli.predict import _print_sequence_result
    seq = write_sequence(str(tmp_path / "video"), frames=3)
    bad = os.path.join(seq, "left", "000001.png")
    data = bytearray(open(bad, "rb").read())
    start = data.index(b"IDAT")  # its data spoilt; its header and IEND end intact: passes the listing
    data[start + 4:start + 20] = bytes(16)
    open(bad, "wb").write(bytes(data))
    result = run_sequences([seq], str(tmp_path / "out"))
    # frame 0: disparity but no flow (needs left 1); frame 1: nothing; frame 2: its disparity
    assert (result["written"], result["partial"], result["failed"], result["skipped"]) == (1, 1, 1, 0)
    assert len([p for p in result["problems"] if "000001" in p]) == 1, result["problems"]
    from flow2stereo_tf.serving.predict_files import PredictResult
    _print_sequence_result(PredictResult("sequences", "float32", **result), "OUT")
    out, err = capsys.readouterr()
    assert "wrote 1 frame(s), 1 in part, 1 not at all, skipped 0 already complete, of 3, in OUT" in out
    assert err.count("000001.png") == 1


def test_swapped_left_and_right_views_are_warned(tmp_path):
    seq = write_sequence(str(tmp_path / "video"), frames=2)
    left, right = os.path.join(seq, "left"), os.path.join(seq, "right")
    model = KnownFlow(vertical=False)
    assert run_sequences([left, right], str(tmp_path / "ok"), model=model)["swap_warning"] is None
    swapped = run_sequences([right, left], str(tmp_path / "swapped"), model=model)
    assert "swapped" in swapped["swap_warning"] and "mean u +4.50 px" in swapped["swap_warning"]
    pair = predict_files.prepare_pair(os.path.join(right, "000000.png"), os.path.join(left, "000000.png"),
                                      str(tmp_path / "pair"), stereo=True)
    assert "swapped" in predict_files.predict_pair_files(model, pair)["swap_warning"]


# ------------------------------------------------------------------ folders and messages
def test_a_data_root_whose_folder_name_has_a_comma_works(tmp_path):
    from flow2stereo_tf.data.datasets import find_training_samples
    video = write_video(tmp_path / "drive 1,2", frames=3)
    config = Config().override({"data.dataset": "folders", "data.root": video})
    config.to_ini(str(tmp_path / "config.ini"))
    again = Config.from_ini(str(tmp_path / "config.ini"))
    assert again.data.root == video
    assert [s.paths[0] for s in find_training_samples(again.data)] == [
        os.path.join(video, "left", f"{t:02d}.png") for t in range(2)]
    first, second = write_video(tmp_path / "drive 3", frames=2), write_video(tmp_path / "drive 4", frames=2)
    both = Config().override({"data.dataset": "folders", "data.root": f"{first},{second}"})  # still a list
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert len(find_training_samples(both.data)) == 2


def test_the_folder_warning_is_plain_lines_without_python_source(tmp_path, capsys, monkeypatch):
    video = write_video(tmp_path / "video", frames=3)
    os.remove(os.path.join(video, "right", "02.png"))

    def as_python_shows_it(message, category, filename, lineno, file=None, line=None):
        sys.stderr.write(warnings.formatwarning(message, category, filename, lineno, line))

    monkeypatch.setattr(warnings, "showwarning", as_python_shows_it)  # outside pytest's recorder
    with warnings.catch_warnings():
        warnings.simplefilter("always")
        assert main(targets_argv(str(tmp_path / "no_teacher"), video, tmp_path / "out")) == 2
    err = capsys.readouterr().err
    assert "warning: 1 sample(s) skipped" in err and "02.png" in err
    assert "warnings.warn" not in err and ".py:" not in err, err

