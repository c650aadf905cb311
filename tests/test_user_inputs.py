"""Faults and bad inputs of the user-facing commands: each gives the project's own error, early.

make-synthetic into a used folder, checkpoints of another model, NaN / empty / badly sized
inputs of predict_flow, predict's flags and --out, eval's inference size on the synthetic
world, and an exported SavedModel given as the checkpoint.
"""
import json
import os

import numpy as np
import pytest
import tensorflow as tf

import flow2stereo_tf as f2s
from flow2stereo_tf.cli import main
from flow2stereo_tf.config import Config
from flow2stereo_tf.data import io
from flow2stereo_tf.errors import CheckpointError, ConfigError, DataError, ShapeError
from flow2stereo_tf.networks.model_io import load_model, save_model


def _image_files(folder):
    out = []
    for dirpath, _, files in os.walk(folder):
        out += [os.path.relpath(os.path.join(dirpath, f), folder) for f in files if f.endswith(".png")]
    return sorted(out)


def _make(out, scenes, *extra):
    return main(["make-synthetic", str(out), "--scenes", str(scenes), "--size", "24x48", "--difficulty",
                 "easy", "--correspondences", "none", "--workers", "1", "--quiet", *extra])


# ------------------------------------------------------------------ make-synthetic
def test_make_synthetic_refuses_a_used_folder_and_overwrite_replaces_only_the_world(tmp_path, capsys):
    from flow2stereo_tf.data.datasets import eval_samples
    out = tmp_path / "world"
    assert _make(out, 2) == 0
    before = _image_files(out)
    # 2 scenes x (21 frames x 2 cameras + 2 x 2 benchmark images + 7 ground-truth maps)
    assert len(before) == 2 * (42 + 4 + 7)
    assert _make(out, 1) == 2
    err = capsys.readouterr().err
    assert "already holds a synthetic world of 2 scenes" in err and "--overwrite" in err
    assert "Traceback" not in err and _image_files(out) == before
    (out / "notes.txt").write_text("mine")
    assert _make(out, 1, "--overwrite") == 0
    assert json.load(open(out / "world.json"))["scenes"] == 1
    assert len(_image_files(out)) == 42 + 4 + 7          # no scene 000001 left over
    assert [s.name for s in eval_samples(str(out), "synthetic")] == ["000000"]
    assert (out / "notes.txt").read_text() == "mine"     # only the world's own entries are deleted
    assert not (out / ".rendering").exists()


@pytest.mark.parametrize("overwrite", [False, True])
def test_make_synthetic_never_deletes_a_folder_that_is_not_a_world(tmp_path, capsys, overwrite):
    flag = ["--overwrite"] if overwrite else []
    foreign = tmp_path / "data"
    foreign.mkdir()
    (foreign / "keep.txt").write_text("mine")
    assert _make(foreign, 1, *flag) == 2
    assert "not a synthetic world" in capsys.readouterr().err
    assert os.listdir(foreign) == ["keep.txt"]
    # A KITTI root has the same tree names as a world, but no world.json: never touched.
    kitti = tmp_path / "kitti"
    (kitti / "data_scene_flow" / "training" / "image_2").mkdir(parents=True)
    (kitti / "data_scene_flow" / "training" / "image_2" / "000000_10.png").write_bytes(b"x")
    assert _make(kitti, 1, *flag) == 2
    assert "not a synthetic world" in capsys.readouterr().err
    assert (kitti / "data_scene_flow" / "training" / "image_2" / "000000_10.png").read_bytes() == b"x"


def test_an_interrupted_render_is_cleared_and_redone(tmp_path):
    from flow2stereo_tf.data.synthetic import PARTIAL_MARKER, render_world
    out = tmp_path / "world"
    stale = out / "data_scene_flow" / "training" / "image_2" / "000007_10.png"
    stale.parent.mkdir(parents=True)
    stale.write_bytes(b"old")
    (out / PARTIAL_MARKER).write_text("")
    render_world(str(out), scenes=1, size=(24, 48), difficulty="easy", correspondences="none")
    assert not stale.exists() and not (out / PARTIAL_MARKER).exists()
    with pytest.raises(ConfigError, match="already holds"):
        render_world(str(out), scenes=1, size=(24, 48), difficulty="easy", correspondences="none")


# ------------------------------------------------------------------ checkpoints of another model
def _selflow_run(folder):
    """A training-run folder (model + Adam slots + step) of a SelFlowNet, with a ddflow config."""
    model = f2s.SelFlowNet()
    opt = tf.keras.optimizers.Adam()
    opt.build(model.trainable_variables)
    tf.train.Checkpoint(model=model, optimizer=opt, step=tf.Variable(3)).save(
        os.path.join(folder, "checkpoints", "ckpt"))
    Config().to_ini(os.path.join(folder, "config.ini"))  # architecture = ddflow
    return model


def test_a_checkpoint_of_another_model_gives_a_short_error(tmp_path, capfd):
    run = str(tmp_path / "run")
    selflow = _selflow_run(run)
    capfd.readouterr()
    with pytest.raises(CheckpointError) as info:
        load_model(run)
    message = str(info.value)
    printed = capfd.readouterr()
    assert len(printed.out) + len(printed.err) < 500, printed.err[:2000]   # was ~900 lines, 40 KB
    assert len(message.splitlines()) <= 3 and len(message) < 600, message
    # The first variable whose shape differs, with both shapes (read from the two networks).
    ours = tuple(f2s.PWCFlow().estimator_level_6.conv1.kernel.shape)
    theirs = tuple(selflow.estimator_level_6.conv1.kernel.shape)
    assert ours != theirs
    assert "estimator_level_6/conv1/kernel" in message
    assert str(ours) in message and str(theirs) in message
    assert "fit a selflow model" in message


def test_a_model_folder_of_another_model_gives_a_short_error(tmp_path, capfd):
    folder = str(tmp_path / "model")
    save_model(f2s.SelFlowNet(), Config().override({"model.architecture": "selflow"}), folder)
    with open(os.path.join(folder, "model.json"), "w") as f:   # mislabelled as the 2-frame net
        json.dump({"architecture": "ddflow"}, f)
    capfd.readouterr()
    with pytest.raises(CheckpointError, match="do not fit a ddflow model") as info:
        load_model(folder)
    assert len(str(info.value).splitlines()) <= 3 and len(str(info.value)) < 600
    assert "selflow" in str(info.value)
    printed = capfd.readouterr()
    assert len(printed.out) + len(printed.err) < 500


# ------------------------------------------------------------------ predict_flow inputs
@pytest.fixture(scope="module")
def net():
    return f2s.PWCFlow()


@pytest.mark.parametrize("case,error,pattern", [
    ("nan", DataError, "NaN"),
    ("inf", DataError, "infinite"),
    ("empty_hw", ShapeError, "empty"),
    ("empty_batch", ShapeError, "empty"),
    ("negative", ShapeError, "positive"),
    ("negative_hw", ShapeError, "positive"),
    ("zero_side", ShapeError, "positive"),
    ("height_only", ShapeError, "both"),
    ("not_64", ShapeError, "multiples of 64"),
    ("huge", ShapeError, "at most 8192"),
])
def test_predict_flow_bad_inputs_give_the_projects_errors(net, case, error, pattern):
    img = np.random.default_rng(0).random((64, 128, 3), dtype=np.float32)
    a, b, kw = img, img.copy(), {}
    if case == "nan":
        b[10, 20, 1] = np.nan
    elif case == "inf":
        a[0, 0, 0] = np.inf
    elif case == "empty_hw":
        a = b = np.zeros((0, 0, 3), np.float32)
    elif case == "empty_batch":
        a = b = np.zeros((0, 64, 128, 3), np.uint8)
    elif case == "negative":
        kw = {"size": (-64, 128)}
    elif case == "negative_hw":
        kw = {"height": -64, "width": 128}
    elif case == "zero_side":
        kw = {"size": (0, 128)}
    elif case == "height_only":
        kw = {"height": 64}
    elif case == "not_64":
        kw = {"size": (100, 130)}
    elif case == "huge":
        kw = {"height": 65536, "width": 65536}
    with pytest.raises(error, match=pattern):
        f2s.predict_flow(net, a, b, **kw)
    with pytest.raises(error, match=pattern):
        f2s.predict_disparity(net, a, b, **kw)


# ------------------------------------------------------------------ predict flags
@pytest.mark.parametrize("flags,expected", [
    (["--height", "64"], "both --height and --width"),
    (["--height", "-64", "--width", "128"], "positive"),
    (["--height", "100", "--width", "128"], "multiples of 64"),
    (["--height", "64000", "--width", "64000"], "at most 8192"),
    (["--out-is-file"], "existing file"),
    (["--out-under-file"], "is a file"),
])
def test_predict_flags_are_checked_before_the_model_loads(tmp_path, capsys, flags, expected):
    rng = np.random.default_rng(1)
    im1, im2 = str(tmp_path / "a.png"), str(tmp_path / "b.png")
    io.write_image(im1, rng.integers(0, 256, (64, 128, 3), dtype=np.uint8))
    io.write_image(im2, rng.integers(0, 256, (64, 128, 3), dtype=np.uint8))
    blocker = tmp_path / "taken.flo"
    blocker.write_text("x")
    out = str(tmp_path / "pred")
    if flags == ["--out-is-file"]:
        flags, out = [], str(blocker)
    elif flags == ["--out-under-file"]:
        flags, out = [], str(blocker / "pred")
    # The checkpoint does not exist: the error must be about the flags, found first.
    rc = main(["predict", im1, im2, "--checkpoint", str(tmp_path / "missing"), "--out", out, *flags])
    err = capsys.readouterr().err
    assert rc == 2 and expected in err and "Traceback" not in err, err
    assert "missing" not in err
    assert blocker.read_text() == "x"


# ------------------------------------------------------------------ eval size on the synthetic world
@pytest.mark.slow  # a long training / benchmark / conversion: CI's slow step
def test_eval_synthetic_runs_at_the_worlds_own_size(tmp_path, capsys, draw, gap):
    from flow2stereo_tf.data.datasets import eval_samples
    from flow2stereo_tf.data.synthetic import render_world
    from flow2stereo_tf.networks.model_io import build_model
    root = str(tmp_path / "world")
    render_world(root, scenes=1, size=(64, 128), seed=1 + draw, difficulty="easy", correspondences="none")
    tf.keras.utils.set_random_seed(3 + draw)
    model_dir = save_model(build_model(), None, str(tmp_path / "model"))
    args = ["eval", "--dataset", "synthetic", "--root", root, "--checkpoint", model_dir,
            "--no-progress", "--out", str(tmp_path / "tables")]
    assert main(args + ["--json", str(tmp_path / "native.json")]) == 0
    printed = capsys.readouterr().out
    assert "at 64x128 (the images' own size" in printed
    assert main(args + ["--height", "128", "--width", "256", "--json", str(tmp_path / "big.json")]) == 0
    assert "at 128x256 (bilinear resize from 64x128 images)" in capsys.readouterr().out
    # EPE-all recomputed in numpy from predict_flow at the native size (no resize).
    model = load_model(model_dir)
    d = eval_samples(root, "synthetic")[0].load()
    flow = f2s.predict_flow(model, d["image_1"], d["image_3"])
    valid = d["flow_valid_occ"]
    epe = float(np.linalg.norm(flow - d["flow_gt"], axis=-1)[valid].mean())
    native = json.load(open(tmp_path / "native.json"))["flow"]["EPE-all"]
    big = json.load(open(tmp_path / "big.json"))["flow"]["EPE-all"]
    gap.allclose("EPE-all, eval CLI vs numpy of predict_flow", native, epe, 1e-4, 0.0,
                 "the warp's border rule, where eval's batching moves the flows by rounding")
    assert big != pytest.approx(epe, rel=1e-4)


# ------------------------------------------------------------------ a SavedModel as the checkpoint
def _fake_saved_model(folder, model, with_weights):
    """The real assets writer of the export, beside a stand-in saved_model.pb (no tracing)."""
    from flow2stereo_tf.serving.saved_model import _write_assets, export_metadata
    os.makedirs(os.path.join(folder, "assets"))
    config = Config().override({"model.correlation": "matmul"})
    meta = export_metadata(model, config, None, "bilinear", with_weights)
    _write_assets(os.path.join(folder, "assets"), model, config, meta, with_weights)
    open(os.path.join(folder, "saved_model.pb"), "wb").close()


def test_an_exported_saved_model_folder_is_accepted_as_checkpoint(tmp_path):
    tf.keras.utils.set_random_seed(5)
    model = f2s.PWCFlow()
    sm = str(tmp_path / "sm")
    _fake_saved_model(sm, model, with_weights=True)
    again = load_model(sm)
    for a, b in zip(model.get_weights(), again.get_weights()):
        np.testing.assert_array_equal(a, b)
    bare = str(tmp_path / "bare")
    _fake_saved_model(bare, model, with_weights=False)
    with pytest.raises(CheckpointError, match="--no-keras-weights"):
        load_model(bare)


# ------------------------------------------------------------------ config files
@pytest.mark.parametrize("text, expected", [
    ("[train]\nbatch_size = one\n", "[train] batch_size = 'one' is not a valid int"),
    ("steps = 3\n[train]\n", "line 1: 'steps = 3' comes before any [section] header"),
    ("[train]\nsteps = 3\njust words\n", "not a key = value line: line 3: 'just words'"),
    ("[train]\nsteps = 3\nsteps = 4\n", "line 3: option 'steps' in section 'train' already exists"),
    # configparser would copy [DEFAULT]'s keys into every section, or drop them with no other section
    ("[DEFAULT]\nsteps = 3\n", "unknown section [DEFAULT]"),
    ("[DEFAULT]\n[train]\nsteps = 3\n", "unknown section [DEFAULT]"),
    ("[train]\nsteps = 3\n[DEFAULT]\nlearning_rate = 0.5\n", "unknown section [DEFAULT]"),
])
def test_a_bad_config_file_gives_one_line_naming_the_file(tmp_path, capsys, text, expected):
    ini = tmp_path / "mine.ini"
    ini.write_text(text)
    assert main(["train", "--config", str(ini), "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.splitlines() == [err], err
    assert str(ini) in err and expected in err, err
    assert not (tmp_path / "run").exists()


def test_inline_comments_are_comments_as_the_docs_write_them():
    """docs/cli.md's [train] block, comments after the values and on their own indented lines."""
    from doc_commands import ROOT, fenced_blocks
    with open(os.path.join(ROOT, "docs", "cli.md"), encoding="utf-8") as f:
        blocks = [lines for language, _, lines in fenced_blocks(f.read()) if language == "ini"]
    assert blocks
    for lines in blocks:
        cfg = Config.from_string("\n".join(lines), source="docs/cli.md")
        assert (cfg.train.strategy, cfg.train.precision, cfg.train.jit_compile) == (
            "mirrored", "auto", "auto")
    text = ("[train]\nsteps = 7 # seven\nbatch_size = 2 ; two\n"
            "[data]\nroot = /data/k#1;x   ; a ';' or '#' inside a word stays\n")
    cfg = Config.from_string(text)
    assert (cfg.train.steps, cfg.train.batch_size, cfg.data.root) == (7, 2, "/data/k#1;x")


@pytest.mark.parametrize("value", ["/data/my #1", "/data/a ;b"])
def test_a_value_that_config_ini_would_cut_at_a_comment_is_refused(value):
    with pytest.raises(ConfigError, match="starts a comment"):
        Config().override({"data.root": value})


def test_a_config_saved_with_a_utf8_bom_reads_as_without(tmp_path):
    """Notepad and other Windows editors start a UTF-8 file with a byte order mark."""
    from flow2stereo_tf.evaluation.size_policy import ini_sets_eval_size
    ini = tmp_path / "mine.ini"
    ini.write_bytes(b"\xef\xbb\xbf[train]\nsteps = 7\n[eval]\nheight = 128\n")
    config = Config.from_ini(str(ini))
    assert (config.train.steps, config.eval.height) == (7, 128)
    assert ini_sets_eval_size(str(ini))  # eval's own look at the file reads it alike


def test_flow2stereo_version_prints_the_packages_version(capsys):
    import re
    with pytest.raises(SystemExit) as info:
        main(["--version"])
    assert info.value.code == 0
    assert capsys.readouterr().out == f"flow2stereo {f2s.__version__}\n"
    setup_py = open(os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "setup.py"),
                    encoding="utf-8").read()
    assert "version=VERSION" in setup_py and '"0.' not in setup_py  # setup.py takes it from the package
    assert re.fullmatch(r"\d+\.\d+\.\d+", f2s.__version__)


def test_the_saved_config_names_the_module_that_documents_its_keys(tmp_path):
    path = tmp_path / "config.ini"
    Config().to_ini(str(path))
    header = path.read_text().splitlines()[0]
    documented = header.split("documented in ")[1].rstrip(")")
    assert os.path.isfile(os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                                       documented)), header
