"""Every user-facing command, once per kind of bad input that applies to it.

Each case calls ``flow2stereo_tf.cli.main(argv)`` in-process and checks the CLI contract for a
user mistake: exit status 2, exactly one ``flow2stereo CMD: error: ...`` line on stderr that names
the offending file or config key, no traceback, and nothing half-written left behind (a new output
path does not exist afterwards; an existing one is byte-identical to before).

The fixtures are built once per module: a 1-scene 64x128 synthetic world, a model folder
(``save_model``) and a run folder whose only checkpoint has its ``.data`` file cut in half.
"""
import os

os.environ["TF_CPP_MIN_LOG_LEVEL"] = "3"  # before TensorFlow is imported: no C++ log lines

import glob  # noqa: E402
import re  # noqa: E402
import shutil  # noqa: E402
from dataclasses import dataclass, field  # noqa: E402
from typing import Callable, Dict, List, Optional, Sequence  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TINY_INI = os.path.join(REPO, "configs", "synthetic_tiny.ini")
# TF / absl log lines that may reach stderr despite TF_CPP_MIN_LOG_LEVEL.
_LOG_LINE = re.compile(r"^([IWEF]\d{4} |\d{4}-\d\d-\d\d[ T]\d\d:|WARNING: All log messages)")


# ------------------------------------------------------------------ helpers
def png_bytes(height=64, width=128, seed=0) -> bytes:
    rng = np.random.default_rng(seed)
    ok, buf = cv2.imencode(".png", rng.integers(0, 256, (height, width, 3), dtype=np.uint8))
    assert ok
    return buf.tobytes()


def write_bytes(path, data: bytes) -> str:
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "wb") as f:
        f.write(data)
    return path


def truncate_png(path) -> str:
    """Keep the first 60% of a real PNG: a valid signature and header, the data and IEND cut."""
    with open(path, "rb") as f:
        data = f.read()
    return write_bytes(path, data[:int(len(data) * 0.6)])


def snapshot(path) -> Optional[Dict[str, bytes]]:
    """None if ``path`` does not exist, else {relative path: bytes} of every file (and folder)."""
    if not os.path.lexists(path):
        return None
    if not os.path.isdir(path):
        with open(path, "rb") as f:
            return {".": f.read()}
    out = {}
    for dirpath, dirnames, filenames in os.walk(path):
        for d in dirnames:
            out[os.path.relpath(os.path.join(dirpath, d), path) + "/"] = b""
        for name in filenames:
            p = os.path.join(dirpath, name)
            with open(p, "rb") as f:
                out[os.path.relpath(p, path)] = f.read()
    return out


def copy_world(world, dest) -> str:
    shutil.copytree(world, dest)
    return str(dest)


# ------------------------------------------------------------------ fixtures (once per module)
@pytest.fixture(scope="module")
def env(tmp_path_factory):
    import tensorflow as tf

    from flow2stereo_tf.config import Config
    from flow2stereo_tf.data.synthetic import render_world
    from flow2stereo_tf.networks.model_io import build_model, save_model

    root = tmp_path_factory.mktemp("bad_inputs")
    world = str(root / "world")
    render_world(world, scenes=1, size=(64, 128), seed=0, difficulty="easy", correspondences="none")

    model = build_model(Config())
    model([tf.zeros([1, 64, 128, 3]), tf.zeros([1, 64, 128, 3])])
    model_dir = save_model(model, Config(), str(root / "model"))

    # A run folder (as `train` writes it) whose only checkpoint lost the second half of its data.
    damaged_run = root / "damaged_run"
    manager = tf.train.CheckpointManager(
        tf.train.Checkpoint(model=model, step=tf.Variable(1, dtype=tf.int64)),
        str(damaged_run / "checkpoints"), max_to_keep=1, checkpoint_name="ckpt")
    prefix = manager.save(checkpoint_number=1)
    Config().to_ini(str(damaged_run / "config.ini"))
    (data,) = glob.glob(prefix + ".data-*")
    with open(data, "r+b") as f:
        f.truncate(os.path.getsize(data) // 2)

    images = root / "images"
    good = write_bytes(str(images / "good.png"), png_bytes(64, 128, seed=1))
    good2 = write_bytes(str(images / "good2.png"), png_bytes(64, 128, seed=2))
    wide = write_bytes(str(images / "wide_64x192.png"), png_bytes(64, 192, seed=3))
    corrupt = write_bytes(str(images / "corrupt.png"),
                          np.random.default_rng(4).integers(0, 256, 3000, dtype=np.uint8).tobytes())
    cut = truncate_png(write_bytes(str(images / "truncated.png"), png_bytes(64, 128, seed=5)))
    return {"root": str(root), "world": world, "model": model_dir, "damaged_run": str(damaged_run),
            "damaged_ckpt": prefix, "good": good, "good2": good2, "wide": wide,
            "corrupt": corrupt, "truncated": cut}


# ------------------------------------------------------------------ the cases
@dataclass
class Case:
    argv: List[str]
    names: Sequence[str]                     # each must appear in the error line
    new: Sequence[str] = ()                  # outputs that must not exist afterwards
    kept: Sequence[str] = ()                 # existing paths that must be byte-identical afterwards
    check: Optional[Callable[[], None]] = None   # extra check after the command
    forbid: Sequence[str] = field(default_factory=list)  # functions that must not run: "module:attr"


def _train(env, tmp, *extra, config=TINY_INI, run=None):
    run = run or os.path.join(tmp, "run")
    return ["train", "--config", config, "--out", run, "--no-progress",
            "--set", f"data.root={env['world']}", *extra], run


def _existing_run(tmp) -> str:
    """A run folder from an earlier invocation: its config.ini must not be replaced."""
    from flow2stereo_tf.config import Config
    run = os.path.join(tmp, "run")
    os.makedirs(run)
    Config.from_ini(TINY_INI).to_ini(os.path.join(run, "config.ini"))
    return run


def case_train_missing_config(env, tmp):
    missing = os.path.join(tmp, "missing.ini")
    argv, run = _train(env, tmp, config=missing)
    return Case(argv, [missing], new=[run])


def _train_bad_set(setting, names):
    def make(env, tmp):
        run = _existing_run(tmp)
        argv, _ = _train(env, tmp, "--set", setting, run=run)
        return Case(argv, names, kept=[run, env["world"]])
    return make


def case_train_truncated_training_png(env, tmp):
    world = copy_world(env["world"], os.path.join(tmp, "world"))
    bad = truncate_png(os.path.join(world, "data_scene_flow_multiview", "training", "image_2",
                                    "000000_05.png"))
    before = snapshot(world)
    run = os.path.join(tmp, "run")
    argv = ["train", "--config", TINY_INI, "--out", run, "--no-progress", "--steps", "1",
            "--set", f"data.root={world}", "--set", "train.image_summary_every=0"]

    def check():
        from flow2stereo_tf.storage.checkpoints import checkpoint_damage, checkpoint_prefixes
        assert snapshot(world) == before
        ckpts = os.path.join(run, "checkpoints")
        if os.path.isdir(ckpts):  # any checkpoint left is complete, and no temporary files
            for prefix in checkpoint_prefixes(ckpts):
                assert checkpoint_damage(prefix) is None, prefix
            assert not [n for n in os.listdir(ckpts) if "tmp" in n or "temp" in n], os.listdir(ckpts)
    return Case(argv, [bad], check=check)


def case_predict_missing_image(env, tmp):
    missing, out = os.path.join(tmp, "missing.png"), os.path.join(tmp, "pred")
    return Case(["predict", env["good"], missing, "--checkpoint", env["model"], "--out", out],
                [missing], new=[out], forbid=["flow2stereo_tf.networks.model_io:load_model"])


def _predict_image(key):
    def make(env, tmp):
        out = os.path.join(tmp, "pred")
        return Case(["predict", env["good"], env[key], "--checkpoint", env["model"], "--out", out],
                    [env[key]], new=[out], kept=[env[key]], forbid=["flow2stereo_tf.networks.model_io:load_model"])
    return make


def case_predict_different_sizes(env, tmp):
    out = os.path.join(tmp, "pred")
    return Case(["predict", env["good"], env["wide"], "--checkpoint", env["model"], "--out", out],
                [env["good"], env["wide"]], new=[out], forbid=["flow2stereo_tf.networks.model_io:load_model"])


def _predict_size(*flags, names=("--height",)):
    def make(env, tmp):
        out = os.path.join(tmp, "pred")
        return Case(["predict", env["good"], env["good2"], "--checkpoint", env["model"],
                     "--out", out, *flags], list(names), new=[out],
                    forbid=["flow2stereo_tf.networks.model_io:load_model"])
    return make


def case_predict_out_is_a_file(env, tmp):
    out = write_bytes(os.path.join(tmp, "results.txt"), b"my notes\n")
    return Case(["predict", env["good"], env["good2"], "--checkpoint", env["model"], "--out", out],
                [out], kept=[out], forbid=["flow2stereo_tf.networks.model_io:load_model", "flow2stereo_tf.serving.predict_files:predict_pair_files"])


def _predict_damaged(env, tmp):
    out = os.path.join(tmp, "pred")
    return Case(["predict", env["good"], env["good2"], "--checkpoint", env["damaged_run"],
                 "--out", out], [env["damaged_run"], os.path.basename(env["damaged_ckpt"])],
                new=[out], kept=[env["damaged_run"]])


def _eval(env, tmp, root, checkpoint, names, kept=()):
    out, js = os.path.join(tmp, "tables"), os.path.join(tmp, "result.json")
    return Case(["eval", "--dataset", "synthetic", "--root", root, "--checkpoint", checkpoint,
                 "--out", out, "--json", js, "--no-progress"], names, new=[out, js], kept=kept)


def case_eval_missing_checkpoint(env, tmp):
    missing = os.path.join(tmp, "no_such_run")
    return _eval(env, tmp, env["world"], missing, [missing], kept=[env["world"]])


def case_eval_truncated_png(env, tmp):
    world = copy_world(env["world"], os.path.join(tmp, "world"))
    bad = truncate_png(os.path.join(world, "data_scene_flow", "training", "image_2", "000000_10.png"))
    return _eval(env, tmp, world, env["model"], [bad], kept=[world, env["model"]])


def case_eval_damaged_checkpoint(env, tmp):
    return _eval(env, tmp, env["world"], env["damaged_run"],
                 [env["damaged_run"], os.path.basename(env["damaged_ckpt"])],
                 kept=[env["damaged_run"], env["world"]])


def case_export_missing_checkpoint(env, tmp):
    missing, out = os.path.join(tmp, "no_such_run"), os.path.join(tmp, "export", "1")
    return Case(["export", "--checkpoint", missing, "--out", out], [missing],
                new=[out, os.path.dirname(out)])


def case_export_damaged_checkpoint(env, tmp):
    out = os.path.join(tmp, "export")
    return Case(["export", "--checkpoint", env["damaged_run"], "--out", out],
                [env["damaged_run"], os.path.basename(env["damaged_ckpt"])],
                new=[out], kept=[env["damaged_run"]])


def case_convert_tf1_missing_prefix(env, tmp):
    missing, out = os.path.join(tmp, "tf1", "model"), os.path.join(tmp, "converted")
    return Case(["convert-tf1", missing, out], [missing], new=[out])


def case_targets_damaged_teacher(env, tmp):
    out = os.path.join(tmp, "targets")
    return Case(["generate-targets", "--checkpoint", env["damaged_run"], "--config", TINY_INI,
                 "--set", f"data.root={env['world']}", "--out", out, "--no-progress"],
                [env["damaged_run"], os.path.basename(env["damaged_ckpt"])],
                new=[out], kept=[env["damaged_run"], env["world"]])


def case_targets_missing_teacher(env, tmp):
    missing, out = os.path.join(tmp, "no_teacher"), os.path.join(tmp, "targets")
    return Case(["generate-targets", "--checkpoint", missing, "--config", TINY_INI,
                 "--set", f"data.root={env['world']}", "--out", out, "--no-progress"],
                [missing], new=[out])


# Output paths the kernel refuses (procfs, sysfs) whatever the permissions say, so even root
# meets the OSError: one line and exit 2, like every other bad --out.
UNWRITABLE_OUTPUTS = ("/proc/flow2stereo_out", "/sys/kernel/flow2stereo_out")


def _predict_unwritable(out, folder=False):
    def make(env, tmp):
        if folder:  # a stereo sequence of two frames
            for side, key in (("left", "good"), ("right", "good2")):
                for t in (0, 1):
                    write_bytes(os.path.join(tmp, "video", side, f"{t}.png"), open(env[key], "rb").read())
            inputs = [os.path.join(tmp, "video")]
        else:
            inputs = [env["good"], env["good2"]]
        return Case(["predict", *inputs, "--checkpoint", env["model"], "--out", out], [out], new=[out])
    return make


def _make_synthetic_unwritable(out):
    def make(env, tmp):
        return Case(["make-synthetic", out, "--scenes", "1", "--size", "32x64", "--difficulty", "easy",
                     "--correspondences", "none", "--workers", "1", "--quiet"], [out], new=[out])
    return make


def _make_synthetic(into):
    def make(env, tmp):
        out = os.path.join(tmp, "data")
        if into == "world":
            copy_world(env["world"], out)
        else:
            write_bytes(os.path.join(out, "notes.txt"), b"mine\n")
        return Case(["make-synthetic", out, "--scenes", "1", "--size", "64x128", "--difficulty",
                     "easy", "--correspondences", "none", "--workers", "1", "--quiet"],
                    [out], kept=[out])
    return make


def case_demo_out_is_a_file(env, tmp):
    out = write_bytes(os.path.join(tmp, "demo.txt"), b"my notes\n")
    return Case(["demo", "--quick", "--out", out], [out], kept=[out],
                forbid=["flow2stereo_tf.demo.run:ensure_world", "flow2stereo_tf.demo.run:train_run"])


def case_train_unknown_key_new_run(env, tmp):
    argv, run = _train(env, tmp, "--set", "train.no_such_key=1")
    return Case(argv, ["no_such_key"], new=[run])


def case_train_config_not_text(env, tmp):
    argv, run = _train(env, tmp, config=env["good"])  # a PNG given as the INI file
    return Case(argv, [env["good"]], new=[run], kept=[env["good"]])


def case_train_missing_data_root(env, tmp):
    missing = os.path.join(tmp, "no_such_world")
    run = os.path.join(tmp, "run")
    return Case(["train", "--config", TINY_INI, "--out", run, "--no-progress",
                 "--set", f"data.root={missing}"], [missing], new=[run])


def case_train_out_is_a_file(env, tmp):
    out = write_bytes(os.path.join(tmp, "run.txt"), b"my notes\n")
    argv, _ = _train(env, tmp, run=out)
    return Case(argv, [out], kept=[out])


def case_eval_out_is_a_file(env, tmp):
    out, js = write_bytes(os.path.join(tmp, "tables.txt"), b"my notes\n"), os.path.join(tmp, "r.json")
    return Case(["eval", "--dataset", "synthetic", "--root", env["world"], "--checkpoint",
                 env["model"], "--out", out, "--json", js, "--no-progress"], [out],
                new=[js], kept=[out, env["model"]])


def case_eval_json_is_a_folder(env, tmp):
    js, out = os.path.join(tmp, "results"), os.path.join(tmp, "tables")
    write_bytes(os.path.join(js, "keep.txt"), b"mine\n")
    return Case(["eval", "--dataset", "synthetic", "--root", env["world"], "--checkpoint",
                 env["model"], "--out", out, "--json", js, "--no-progress"], [js],
                new=[out], kept=[js, env["model"]])


def case_export_out_is_a_file(env, tmp):
    out = write_bytes(os.path.join(tmp, "export.txt"), b"my notes\n")
    return Case(["export", "--checkpoint", env["model"], "--out", out], [out], kept=[out])


def case_convert_tf1_out_is_a_file(env, tmp):
    prefix = os.path.join(REPO, "tests", "data", "tf1_golden", "ddflow_ckpt", "model")
    out = write_bytes(os.path.join(tmp, "converted.txt"), b"my notes\n")
    return Case(["convert-tf1", prefix, out], [out], kept=[out])


def case_targets_out_is_a_file(env, tmp):
    out = write_bytes(os.path.join(tmp, "targets.txt"), b"my notes\n")
    return Case(["generate-targets", "--checkpoint", env["model"], "--config", TINY_INI,
                 "--set", f"data.root={env['world']}", "--out", out, "--no-progress", "--limit", "1"],
                [out], kept=[out, env["model"]])


CASES = [
    # missing files
    pytest.param(case_train_missing_config, id="train-missing-config"),
    pytest.param(case_predict_missing_image, id="predict-missing-image"),
    pytest.param(case_eval_missing_checkpoint, id="eval-missing-checkpoint"),
    pytest.param(case_export_missing_checkpoint, id="export-missing-checkpoint"),
    pytest.param(case_convert_tf1_missing_prefix, id="convert-tf1-missing-prefix"),
    pytest.param(case_targets_missing_teacher, id="generate-targets-missing-teacher"),
    # corrupt / truncated PNGs
    pytest.param(_predict_image("corrupt"), id="predict-corrupt-png"),
    pytest.param(_predict_image("truncated"), id="predict-truncated-png"),
    pytest.param(case_train_truncated_training_png, id="train-truncated-training-png"),
    pytest.param(case_eval_truncated_png, id="eval-truncated-png"),
    # wrong shapes / sizes
    pytest.param(case_predict_different_sizes, id="predict-different-image-sizes"),
    pytest.param(_predict_size("--height", "-64", "--width", "128"), id="predict-negative-height"),
    pytest.param(_predict_size("--height", "100", "--width", "128"), id="predict-height-not-multiple-of-64"),
    pytest.param(_predict_size("--height", "128", names=("--height", "--width")),
                 id="predict-height-without-width"),
    # bad config keys / values
    pytest.param(_train_bad_set("train.no_such_key=1", ["no_such_key"]), id="train-unknown-key"),
    pytest.param(_train_bad_set("train.learning_rate=nan", ["learning_rate"]), id="train-learning-rate-nan"),
    pytest.param(_train_bad_set("train.batch_size=inf", ["batch_size"]), id="train-batch-size-inf"),
    pytest.param(_train_bad_set("train.batch_size=-1", ["batch_size"]), id="train-batch-size-negative"),
    pytest.param(_train_bad_set("model.correlation=fancy", ["correlation"]), id="train-correlation-fancy"),
    pytest.param(case_train_unknown_key_new_run, id="train-unknown-key-new-run-folder"),
    pytest.param(case_train_config_not_text, id="train-config-is-a-binary-file"),
    pytest.param(case_train_missing_data_root, id="train-missing-data-root"),
    # outputs in the way
    pytest.param(case_predict_out_is_a_file, id="predict-out-is-a-file"),
    *[pytest.param(_predict_unwritable(p), id=f"predict-out-{p.split('/')[1]}") for p in UNWRITABLE_OUTPUTS],
    *[pytest.param(_predict_unwritable(p, folder=True), id=f"predict-sequence-out-{p.split('/')[1]}")
      for p in UNWRITABLE_OUTPUTS],
    *[pytest.param(_make_synthetic_unwritable(p), id=f"make-synthetic-out-{p.split('/')[1]}")
      for p in UNWRITABLE_OUTPUTS],
    pytest.param(case_export_out_is_a_file, id="export-out-is-a-file"),
    pytest.param(case_train_out_is_a_file, id="train-out-is-a-file"),
    pytest.param(case_eval_out_is_a_file, id="eval-out-is-a-file"),
    pytest.param(case_eval_json_is_a_folder, id="eval-json-is-a-folder"),
    pytest.param(case_convert_tf1_out_is_a_file, id="convert-tf1-out-is-a-file"),
    pytest.param(case_targets_out_is_a_file, id="generate-targets-out-is-a-file"),
    pytest.param(_make_synthetic("world"), id="make-synthetic-into-a-world-without-overwrite"),
    pytest.param(_make_synthetic("notes"), id="make-synthetic-into-a-non-empty-folder"),
    pytest.param(case_demo_out_is_a_file, id="demo-out-is-a-file"),
    # damaged checkpoints
    pytest.param(_predict_damaged, id="predict-damaged-checkpoint"),
    pytest.param(case_eval_damaged_checkpoint, id="eval-damaged-checkpoint"),
    pytest.param(case_export_damaged_checkpoint, id="export-damaged-checkpoint"),
    pytest.param(case_targets_damaged_teacher, id="generate-targets-damaged-teacher"),
]


@pytest.mark.parametrize("make_case", CASES)
def test_bad_input_gives_one_line_exit_2_and_leaves_nothing_behind(make_case, env, tmp_path,
                                                                   capsys, monkeypatch):
    import importlib

    from flow2stereo_tf.cli import main

    case = make_case(env, str(tmp_path))
    for target in case.forbid:
        module, attr = target.split(":")

        def refuse(*a, _t=target, **k):
            raise AssertionError(f"{_t} ran although the input was already known to be bad")
        monkeypatch.setattr(importlib.import_module(module), attr, refuse)
    before = {p: snapshot(p) for p in case.kept}
    assert all(before[p] is not None for p in case.kept)
    assert all(not os.path.lexists(p) for p in case.new), "a new output path exists beforehand"
    capsys.readouterr()

    rc = main(case.argv)
    out, err = capsys.readouterr()

    command = case.argv[0]
    assert "Traceback" not in out + err, err
    ours = [line for line in err.splitlines() if line.startswith("flow2stereo ")]
    others = [line for line in err.splitlines()
              if line.strip() and not line.startswith("flow2stereo ") and not _LOG_LINE.match(line)]
    assert rc == 2, f"exit status {rc}; stderr:\n{err}"
    assert len(ours) == 1, f"expected one error line on stderr, got:\n{err}"
    line = ours[0]
    assert line.startswith(f"flow2stereo {command}: error: "), line
    # No second line of the message (an exception's multi-line text) besides status logs.
    assert not [o for o in others if o.startswith((" ", "\t"))], err
    for name in case.names:
        assert name in line, f"the error does not name {name!r}: {line}"
    for p in case.new:
        assert not os.path.lexists(p), f"{p} was left behind: {snapshot(p) and sorted(snapshot(p))}"
    for p in case.kept:
        assert snapshot(p) == before[p], f"{p} was changed"
    if case.check:
        case.check()
    print(line)  # shown with -rA
