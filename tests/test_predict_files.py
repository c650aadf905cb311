"""``flow2stereo predict`` on files and stereo sequences (serving/predict_files.py).

Most tests run a stand-in network whose flow is known in closed form from its two inputs, so every
written file has an exact expected value: u = 255 (mean(I2) - mean(I1)), v = 255 mean(I1) / 10.
Frames are flat grey levels chosen so that each (frame, pair) gives a different flow.  One test
runs the real network through the command line against ``predict_flow``.
"""
import os
import subprocess
import sys

import cv2
import numpy as np
import pytest
import tensorflow as tf

from flow2stereo_tf.data.io import read_disp_png, read_flo, read_flow_png
from flow2stereo_tf.errors import DataError, ShapeError
from flow2stereo_tf.serving import predict_files
from flow2stereo_tf.serving.predict import predict_flow

H, W = 64, 128  # a multiple of 64: the flow is not rescaled on the way back


class KnownFlow:
    """A stand-in for PWCFlow: {"full_res": [B, H, W, 2]} with u, v from the inputs' mean levels."""

    def __init__(self, vertical=True):
        self.vertical = vertical

    def __call__(self, inputs, training=False):
        first, second = inputs
        level = lambda x: tf.reduce_mean(x, axis=[1, 2, 3], keepdims=True) * 255.0  # noqa: E731
        ones = tf.ones_like(first[..., :1])
        u = (level(second) - level(first)) * ones
        v = (level(first) / 10.0 if self.vertical else 0.0) * ones
        return {"full_res": tf.concat([u, v], axis=-1)}


def left_level(t):
    return 20 + 10 * t


def right_level(t):
    return left_level(t) - 4 - t  # disparity 4 + t


def write_sequence(folder, frames=5, ext=".png"):
    for t in range(frames):
        for side, level in (("left", left_level(t)), ("right", right_level(t))):
            os.makedirs(os.path.join(folder, side), exist_ok=True)
            cv2.imwrite(os.path.join(folder, side, f"{t:06d}{ext}"), np.full((H, W, 3), level, np.uint8))
    return folder


def run_sequences(inputs, out, model=None, **kw):
    jobs = predict_files.prepare_sequences(inputs, out)
    return predict_files.predict_sequences(model or KnownFlow(), jobs, progress=False, **kw)


def test_every_frame_gets_its_flow_to_the_next_left_frame_and_its_disparity(tmp_path):
    seq = write_sequence(str(tmp_path / "video"))
    out = str(tmp_path / "out")
    result = run_sequences([seq], out, batch_size=3)  # 5 frames: a batch of 3, then 2
    assert (result["written"], result["skipped"], result["frames"]) == (5, 0, 5)
    for t in range(5):
        stem = f"{t:06d}"
        disp, valid = read_disp_png(os.path.join(out, "disparity", stem + ".png"))
        assert valid.all() and np.allclose(disp, 4 + t, atol=1 / 256)
        assert os.path.isfile(os.path.join(out, "disparity_color", stem + ".png"))
        flo = os.path.join(out, "flow", stem + ".flo")
        if t == 4:  # the last frame has no t+1
            assert not os.path.exists(flo)
            continue
        expected = np.array([left_level(t + 1) - left_level(t), left_level(t) / 10.0], np.float32)
        np.testing.assert_allclose(read_flo(flo), np.broadcast_to(expected, (H, W, 2)), atol=1e-3)
        np.testing.assert_allclose(read_flow_png(os.path.join(out, "flow", stem + ".png"))[0],
                                   np.broadcast_to(expected, (H, W, 2)), atol=1 / 64)
        assert os.path.isfile(os.path.join(out, "flow_color", stem + ".png"))
    # mean |v| of the left -> right flows: mean of left_level(t) / 10 over the 5 frames
    assert result["mean_abs_v"] == pytest.approx(np.mean([left_level(t) / 10 for t in range(5)]), rel=1e-5)
    assert "unrectified" in result["warning"]


def test_predict_to_files_is_the_whole_command_in_one_call(tmp_path, monkeypatch):
    """Python users make the CLI's one call: a pair and a sequence written with the known flow,
    a mistake reported before any model is loaded, and a finished sequence loading none."""
    loaded = []
    monkeypatch.setattr(predict_files, "load_two_frame_model",
                        lambda path, what, precision: loaded.append(path) or KnownFlow())
    monkeypatch.setattr(predict_files, "model_identity", lambda path: {"path": path, "sha256": "x"})
    a, b = str(tmp_path / "a.png"), str(tmp_path / "b.png")
    cv2.imwrite(a, np.full((H, W, 3), 40, np.uint8))
    cv2.imwrite(b, np.full((H, W, 3), 36, np.uint8))
    options = predict_files.PredictOptions(stereo=True, progress=False)
    pair = predict_files.predict_to_files("model", [a, b], str(tmp_path / "pair"), options)
    assert pair.kind == "pair" and sorted(pair.paths) == sorted(predict_files.FLOW_KINDS + predict_files.DISPARITY_KINDS)
    np.testing.assert_allclose(read_flo(pair.paths["flo"]), np.broadcast_to([-4.0, 4.0], (H, W, 2)), atol=1e-3)
    disp, valid = read_disp_png(pair.paths["disp_png"])
    assert valid.all() and np.allclose(disp, 4, atol=1 / 256)
    assert pair.mean_abs_v == pytest.approx(4.0, rel=1e-5) and "unrectified" in pair.warning
    seq, out = write_sequence(str(tmp_path / "video"), frames=3), str(tmp_path / "seq")
    first = predict_files.predict_to_files("model", [seq], out, options)
    assert (first.kind, first.written, first.skipped, first.frames) == ("sequences", 3, 0, 3)
    assert loaded == ["model", "model"]
    again = predict_files.predict_to_files("model", [seq], out, options)
    assert again.already_complete and loaded == ["model", "model"]  # nothing to do: no model loaded
    with pytest.raises(DataError, match="existing file"):
        predict_files.predict_to_files("model", [a, b], a, options)
    with pytest.raises(DataError, match="holds frames made by"):
        monkeypatch.setattr(predict_files, "model_identity", lambda path: {"path": path, "sha256": "y"})
        predict_files.predict_to_files("other", [seq], out, options)
    assert loaded == ["model", "model"]


def test_a_rectified_input_gets_no_warning_and_left_right_folders_work_as_well(tmp_path):
    seq = write_sequence(str(tmp_path / "video"), frames=3, ext=".jpg")
    out = str(tmp_path / "out")
    result = run_sequences([os.path.join(seq, "left"), os.path.join(seq, "right")], out,
                           model=KnownFlow(vertical=False))
    assert result["mean_abs_v"] == 0.0 and result["warning"] is None
    assert sorted(os.listdir(os.path.join(out, "disparity"))) == ["000000.png", "000001.png", "000002.png"]


class VerticalFlow:
    """A stand-in for PWCFlow: u = -3 and |v| = ``v`` everywhere, its sign alternating by column."""

    def __init__(self, v):
        self.v = v

    def __call__(self, inputs, training=False):
        first, _ = inputs
        signs = tf.where(tf.range(tf.shape(first)[2]) % 2 == 0, 1.0, -1.0)[None, None, :, None]
        v = self.v * signs * tf.ones_like(first[..., :1])
        return {"full_res": tf.concat([-3.0 * tf.ones_like(v), v], axis=-1)}


def test_the_rectification_warning_starts_just_above_the_tolerance(tmp_path):
    tolerance = predict_files.RECTIFICATION_TOLERANCE
    above = tolerance + 2.0 ** -10  # exact in float32 as the tolerance is
    assert np.float32(tolerance) == tolerance and np.float32(above) == above
    seq = write_sequence(str(tmp_path / "video"), frames=2)
    for v, warned in ((tolerance, False), (above, True)):
        result = run_sequences([seq], str(tmp_path / f"seq_{v}"), model=VerticalFlow(v))
        assert result["mean_abs_v"] == v  # exact: every |v| is v
        assert (result["warning"] is not None) == warned, (v, result["warning"])
        job = predict_files.prepare_pair(os.path.join(seq, "left", "000000.png"),
                                         os.path.join(seq, "right", "000000.png"),
                                         str(tmp_path / f"pair_{v}"), stereo=True)
        result = predict_files.predict_pair_files(VerticalFlow(v), job)
        assert result["mean_abs_v"] == v
        assert (result["warning"] is not None) == warned, (v, result["warning"])
    assert "unrectified" in result["warning"] and f"{above:.2f} px" in result["warning"]


def test_several_sequences_go_to_their_own_folders(tmp_path):
    write_sequence(str(tmp_path / "in" / "a"), frames=2)
    write_sequence(str(tmp_path / "in" / "b"), frames=3)
    out = str(tmp_path / "out")
    result = run_sequences([str(tmp_path / "in")], out)
    assert result["frames"] == 5
    assert sorted(os.listdir(os.path.join(out, "a", "flow"))) == ["000000.flo", "000000.png"]
    assert len(os.listdir(os.path.join(out, "b", "disparity"))) == 3


def test_a_second_run_skips_complete_frames_and_redoes_only_what_is_missing(tmp_path):
    seq = write_sequence(str(tmp_path / "video"))
    out = str(tmp_path / "out")
    run_sequences([seq], out)
    os.remove(os.path.join(out, "disparity_color", "000002.png"))
    kept = os.path.join(out, "flow", "000001.flo")
    before = os.stat(kept).st_mtime_ns
    result = run_sequences([seq], out)
    assert (result["written"], result["skipped"]) == (1, 4)
    assert os.path.isfile(os.path.join(out, "disparity_color", "000002.png"))
    assert os.stat(kept).st_mtime_ns == before


def test_a_killed_write_leaves_no_file_and_its_temporary_is_removed_by_the_next_run(tmp_path, monkeypatch):
    seq = write_sequence(str(tmp_path / "video"), frames=3)
    out = str(tmp_path / "out")

    real_write = os.write

    def dies_half_way(fd, data):
        real_write(fd, bytes(data[:4]))  # a few bytes of the first file, then the process "dies"
        raise KeyboardInterrupt

    monkeypatch.setattr(os, "write", dies_half_way)
    with pytest.raises(KeyboardInterrupt):
        run_sequences([seq], out)
    assert os.listdir(os.path.join(out, "flow")) == []  # neither a half file nor its temporary
    monkeypatch.undo()
    # what a SIGKILL leaves: a temporary of a process that no longer runs
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True).stdout.strip()
    stale = os.path.join(out, "flow", f".000000.flo.tmp-{dead}.flo")
    with open(stale, "wb") as f:
        f.write(b"PIEH")
    result = run_sequences([seq], out)
    assert result["written"] == 3 and not os.path.exists(stale)
    assert read_flo(os.path.join(out, "flow", "000000.flo")).shape == (H, W, 2)


def test_missing_and_unreadable_frames_are_reported_and_the_rest_is_written(tmp_path):
    seq = write_sequence(str(tmp_path / "video"), frames=4)
    os.remove(os.path.join(seq, "right", "000001.png"))
    with open(os.path.join(seq, "left", "000003.png"), "wb") as f:
        f.write(b"not an image")
    out = str(tmp_path / "out")
    result = run_sequences([seq], out)
    assert any("000001" in p for p in result["problems"]) and any("000003" in p for p in result["problems"])
    assert sorted(os.listdir(os.path.join(out, "disparity"))) == ["000000.png", "000002.png"]
    # frame 2's flow needs left 3, which is unreadable; frame 1 has a flow but no disparity
    assert sorted(os.listdir(os.path.join(out, "flow"))) == ["000000.flo", "000000.png", "000001.flo",
                                                             "000001.png"]


def test_bad_sequence_inputs_are_one_clear_error(tmp_path):
    with pytest.raises(DataError, match="no stereo frames under"):
        predict_files.prepare_sequences([str(tmp_path)], str(tmp_path / "out"))
    with pytest.raises(DataError, match="is not a folder"):
        predict_files.prepare_sequences([str(tmp_path), str(tmp_path / "x.png")], str(tmp_path / "out"))
    assert not os.path.exists(tmp_path / "out")
    jobs = predict_files.prepare_sequences([write_sequence(str(tmp_path / "v"), frames=2)], "/proc/x")
    with pytest.raises(DataError, match="cannot create the output folder /proc/x"):
        predict_files.predict_sequences(KnownFlow(), jobs, progress=False)


def test_an_h_w_1_image_is_reported_with_the_shape_the_user_gave():
    grey = np.zeros((8, 16, 1), np.uint8)
    with pytest.raises(ShapeError, match=r"got shape \(8, 16, 1\)$"):
        predict_flow(None, grey, grey)  # refused before the model is used
    with pytest.raises(ShapeError, match=r"image1 \(8, 16, 3\) and image2 \(8, 32, 3\) differ"):
        predict_flow(None, np.zeros((8, 16, 3), np.uint8), np.zeros((8, 32, 3), np.uint8))


# ------------------------------------------------------------------ the command, with the real network
FLIPS = "the warp's border rule, where the batch moves the flows by rounding"


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory, draw):
    from flow2stereo_tf.config import Config
    from flow2stereo_tf.networks.model_io import build_model, save_model

    tf.keras.utils.set_random_seed(draw)
    model = build_model(Config())
    model([tf.zeros([1, H, W, 3]), tf.zeros([1, H, W, 3])])
    return save_model(model, Config(), str(tmp_path_factory.mktemp("model") / "model"))


def textured(seed):
    return cv2.GaussianBlur(np.random.default_rng(seed).integers(0, 256, (H, W, 3), dtype=np.uint8), (0, 0), 2)


def test_cli_predict_on_a_sequence_equals_predict_flow_of_each_pair(model_dir, tmp_path, capsys, gap):
    """The CLI's files (batch 2, written and read back) hold predict_flow's numbers (batch 1):
    the batch changes the kernels' rounding, which the warp's border rule can amplify."""
    from flow2stereo_tf.cli import main
    from flow2stereo_tf.networks.model_io import load_model

    seq = tmp_path / "video"
    frames = {(side, t): textured(10 * t + (side == "right")) for side in ("left", "right") for t in range(3)}
    for (side, t), image in frames.items():
        os.makedirs(seq / side, exist_ok=True)
        cv2.imwrite(str(seq / side / f"{t}.png"), image[..., ::-1])
    out = str(tmp_path / "out")
    assert main(["predict", str(seq), "--checkpoint", model_dir, "--out", out, "--no-progress",
                 "--precision", "float32", "--batch-size", "2"]) == 0
    assert "rectification check: mean |v|" in capsys.readouterr().out
    model = load_model(model_dir, precision="float32")
    for t in range(2):
        expected = predict_flow(model, frames[("left", t)], frames[("left", t + 1)])
        gap.check(".flo, max |CLI - predict_flow| px",
                  np.abs(read_flo(os.path.join(out, "flow", f"{t}.flo")) - expected).max(), 1e-3, FLIPS)
    stereo = predict_flow(model, frames[("left", 1)], frames[("right", 1)])
    disp, valid = read_disp_png(os.path.join(out, "disparity", "1.png"))
    # d = max(-u, 0), KITTI's convention (a valid disparity is stored as at least 1/256)
    gap.quantised("disparity PNG, max |CLI - predict_flow| px", disp[valid],
                  np.maximum(-stereo[..., 0], 0)[valid], 1 / 256, 1 / 512 + 1e-3, FLIPS)
    # a finished run of the same model and settings is kept as it is
    capsys.readouterr()
    assert main(["predict", str(seq), "--checkpoint", model_dir, "--out", out, "--precision", "float32"]) == 0
    assert "all 3 frame(s) already complete" in capsys.readouterr().out
    # the pair form writes today's file names, and what made them
    pair_out = str(tmp_path / "pair")
    assert main(["predict", str(seq / "left" / "0.png"), str(seq / "right" / "0.png"), "--checkpoint",
                 model_dir, "--out", pair_out, "--stereo", "--precision", "float32"]) == 0
    assert sorted(os.listdir(pair_out)) == ["disparity.png", "disparity_color.png", "flow.flo", "flow.png",
                                            "flow_color.png", "predict.json", "predict.lock"]
    gap.check(".flo, max |CLI - predict_flow| px", np.abs(read_flo(os.path.join(pair_out, "flow.flo"))
              - predict_flow(model, frames[("left", 0)], frames[("right", 0)])).max(), 1e-3, FLIPS)


def test_cli_predict_verbose_says_what_auto_resolved_to_and_why(model_dir, tmp_path, capsys,
                                                               monkeypatch):
    from flow2stereo_tf import hardware
    from flow2stereo_tf.cli import main

    a, b = tmp_path / "a.png", tmp_path / "b.png"
    cv2.imwrite(str(a), textured(1))
    cv2.imwrite(str(b), textured(2))
    monkeypatch.setattr(hardware, "cpu_flags", lambda: frozenset({"avx2", "fma"}))
    monkeypatch.setattr(hardware, "has_gpu", lambda: False)
    assert main(["predict", str(a), str(b), "--checkpoint", model_dir, "--out",
                 str(tmp_path / "o"), "--verbose"]) == 0
    err = capsys.readouterr().err
    assert "precision auto -> float32" in err and "avx2 machine" in err
    assert "bench_amd_epyc_avx2.json" in err  # the record behind the choice
    assert main(["predict", str(a), str(b), "--checkpoint", model_dir, "--out",
                 str(tmp_path / "p"), "--verbose", "--precision", "float32"]) == 0
    assert "given by --precision" in capsys.readouterr().err


# ------------------------------------------------------------------ what a rerun compares (predict.json)
def test_a_folders_record_is_compared_by_weights_digest_settings_and_overwrite_removes_the_old_frames(tmp_path):
    import json

    from flow2stereo_tf.serving.predict_record import check_folder, claim_folder, predict_maker
    a = {"path": "/runs/a", "checkpoint": "/runs/a/ckpt-8", "step": 8, "sha256": "a" * 64}
    folder = tmp_path / "out"
    frame = folder / "flow" / "00.flo"
    frame.parent.mkdir(parents=True)
    frame.write_bytes(b"old frame")
    outputs = [str(frame)]
    claim_folder(str(folder), outputs, predict_maker(a, None, "bilinear", "float32"), overwrite=False)
    same = lambda identity, precision="float32", size=None: check_folder(  # noqa: E731
        str(folder), outputs, predict_maker(identity, size, "bilinear", precision), overwrite=False)
    same(dict(a, path="/moved/a", checkpoint="/moved/a/ckpt-8"))  # the same weights, moved: kept
    for other in ({"identity": dict(a, sha256="b" * 64)},  # retrained in the same folder
                  {"identity": a, "precision": "mixed_bfloat16"}, {"identity": a, "size": (64, 192)}):
        with pytest.raises(DataError, match="holds frames made by .*--overwrite"):
            same(**other)
    retrained = predict_maker(dict(a, sha256="b" * 64), None, "bilinear", "float32")
    claim_folder(str(folder), outputs, retrained, overwrite=True)
    assert not frame.exists()  # the old frames go with the old record
    assert json.loads((folder / "predict.json").read_text())["model"]["sha256"] == "b" * 64
    # a record of the first format reads as this one
    (folder / "predict.json").write_text(json.dumps({"format": "flow2stereo predict outputs 1", "model": a,
                                                     "size": None, "resize_method": "bilinear",
                                                     "precision": "float32"}))
    frame.write_bytes(b"old frame")
    same(a)
    with pytest.raises(DataError):
        same(a, precision="mixed_bfloat16")


class ConstantFlow:
    """A stand-in network whose flow is (u, 0) everywhere, whatever the inputs."""

    def __init__(self, u):
        self.u = u

    def __call__(self, inputs, training=False):
        first, _ = inputs
        ones = tf.ones_like(first[..., :1])
        return {"full_res": tf.concat([self.u * ones, 0.0 * ones], axis=-1)}


def test_the_pfm_disparity_holds_what_the_png_clips_and_rounds(tmp_path, monkeypatch):
    """d = 300.3 px: the KITTI PNG stores min(round(256 d), 65535) / 256 = 255.996 px, the PFM
    float32(300.3); a rerun without the PFM and --overwrite leaves no old PFM behind."""
    from flow2stereo_tf.data.io import read_pfm
    from flow2stereo_tf.errors import ConfigError
    monkeypatch.setattr(predict_files, "load_two_frame_model", lambda path, what, precision: ConstantFlow(-300.3))
    monkeypatch.setattr(predict_files, "model_identity", lambda path: {"path": path, "sha256": "x"})
    seq, out = write_sequence(str(tmp_path / "video"), frames=2), str(tmp_path / "seq")
    pfm = predict_files.PredictOptions(progress=False, disparity_pfm=True)
    assert predict_files.predict_to_files("model", [seq], out, pfm).written == 2
    for stem in ("000000", "000001"):
        assert read_pfm(os.path.join(out, "disparity", stem + ".pfm")).shape == (H, W)
        assert np.all(read_pfm(os.path.join(out, "disparity", stem + ".pfm")) == np.float32(300.3))
        disp, valid = read_disp_png(os.path.join(out, "disparity", stem + ".png"))
        assert valid.all() and np.all(disp == 65535 / 256)
    plain = predict_files.PredictOptions(progress=False, overwrite=True)
    assert predict_files.predict_to_files("model", [seq], out, plain).written == 2
    assert sorted(os.listdir(os.path.join(out, "disparity"))) == ["000000.png", "000001.png"]
    a, b = str(tmp_path / "a.png"), str(tmp_path / "b.png")
    cv2.imwrite(a, np.full((H, W, 3), 40, np.uint8))
    cv2.imwrite(b, np.full((H, W, 3), 36, np.uint8))
    pair = predict_files.predict_to_files(
        "model", [a, b], str(tmp_path / "pair"), predict_files.PredictOptions(stereo=True, disparity_pfm=True))
    assert np.all(read_pfm(pair.paths["disp_pfm"]) == np.float32(300.3))
    with pytest.raises(ConfigError, match="--stereo"):
        predict_files.predict_to_files("model", [a, b], str(tmp_path / "flow_pair"),
                                       predict_files.PredictOptions(disparity_pfm=True))


def test_a_second_predict_into_a_folder_in_use_is_refused_before_it_writes(tmp_path, monkeypatch):
    """Another live process holds OUT's predict.lock: one line naming its pid, no frame and no
    record written; once it has ended, the same call writes every frame."""
    from flow2stereo_tf.errors import FolderInUse
    monkeypatch.setattr(predict_files, "load_two_frame_model", lambda path, what, precision: KnownFlow())
    monkeypatch.setattr(predict_files, "model_identity", lambda path: {"path": path, "sha256": "x"})
    seq, out = write_sequence(str(tmp_path / "video"), frames=2), str(tmp_path / "out")
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time\n"
         "from flow2stereo_tf.folder_lock import lock_folder\n"
         "lock = lock_folder(sys.argv[1], 'predict.lock', print)\n"
         "print('locked', flush=True)\ntime.sleep(600)", out],
        stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        with pytest.raises(FolderInUse, match=f"in use by pid {holder.pid}.*another --out"):
            predict_files.predict_to_files("model", [seq], out, predict_files.PredictOptions(progress=False))
        assert sorted(os.listdir(out)) == ["predict.lock"]
    finally:
        holder.kill()
        holder.wait()
    done = predict_files.predict_to_files("model", [seq], out, predict_files.PredictOptions(progress=False))
    assert (done.written, done.frames) == (2, 2)


def test_predict_flow_runs_eagerly_first_then_traces_once_per_model_and_lets_the_model_go():
    """A model's first EAGER_PAIRS pairs run eagerly (a one-pair predict pays no trace), later
    ones reuse one traced graph, whatever their size or batch (a retrace per frame would cost
    more than eager execution); and the graph does not keep a deleted model alive."""
    import gc
    import weakref

    from flow2stereo_tf.serving.predict import EAGER_PAIRS

    class Counted(KnownFlow):
        calls = 0  # Python runs __call__ once per trace, or once per frame when not traced

        def __call__(self, inputs, training=False):
            Counted.calls += 1
            return super().__call__(inputs, training)

    model = Counted()
    first = np.full((H, W, 3), 30, np.uint8)
    for n in range(EAGER_PAIRS + 3):
        level = 40 + n
        flow = predict_flow(model, first, np.full((H, W, 3), level, np.uint8))
        np.testing.assert_allclose(flow[..., 0], level - 30, atol=1e-3)  # the stand-in's exact u
        assert Counted.calls == min(n + 1, EAGER_PAIRS + 1)
    for height, batch in ((2 * H, 1), (3 * H, 2), (4 * H, 3)):
        flow = predict_flow(model, np.full((batch, height, W, 3), 30, np.uint8),
                            np.full((batch, height, W, 3), 40, np.uint8))
        assert flow.shape == (batch, height, W, 2)
        np.testing.assert_allclose(flow[..., 0], 10, atol=1e-3)
    assert Counted.calls == EAGER_PAIRS + 1
    gone = weakref.ref(model)
    del model
    gc.collect()
    assert gone() is None
