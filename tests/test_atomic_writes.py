"""A full disk never leaves a cut file under its final name, and the commands say so in one line.

Two ways to fill a disk: a small tmpfs (where the test may mount one: root on Linux) and, always, a
simulated one: ``os.write`` limited to a number of bytes for the files under one folder, with the
short write and then ENOSPC that a full file system gives.  Every file the project writes goes
through ``atomic.write_bytes``; a writer that bypassed it (``cv2.imwrite``, ``open(...).write``)
would not see the simulated limit and would be caught by the tests below writing a file anyway.
"""
import errno
import json
import os
import shutil
import subprocess
import sys
import uuid

import cv2
import numpy as np
import pytest
import tensorflow as tf

from flow2stereo_tf import atomic
from flow2stereo_tf.errors import OutputError

H, W = 64, 192  # the size of the frames in the report of the fault


class SmallDisk:
    """``os.write`` that lets ``capacity`` bytes into files under ``folder``, then fails as a full
    file system does: the write that does not fit is cut short, the next one raises ENOSPC."""

    def __init__(self, folder, capacity):
        self.folder, self.capacity, self.used = os.path.realpath(str(folder)), capacity, 0
        self.real_write = os.write

    def __call__(self, fd, data):
        try:
            target = os.readlink(f"/proc/self/fd/{fd}")
        except OSError:
            target = ""
        if not target.startswith(self.folder + os.sep):
            return self.real_write(fd, data)
        room = self.capacity - self.used
        if room <= 0:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        written = self.real_write(fd, bytes(memoryview(data).cast("B")[:room]))
        self.used += written
        return written


def files_under(folder):
    return sorted(os.path.relpath(os.path.join(d, n), folder) for d, _, names in os.walk(folder) for n in names)


# ------------------------------------------------------------------ the writer itself
def test_a_short_write_is_continued_until_every_byte_is_out(tmp_path, monkeypatch):
    real = os.write
    monkeypatch.setattr(os, "write", lambda fd, data: real(fd, bytes(memoryview(data).cast("B")[:7])))
    data = bytes(range(256)) * 5
    atomic.write_bytes(str(tmp_path / "f.bin"), data)
    assert (tmp_path / "f.bin").read_bytes() == data


def test_a_full_disk_keeps_the_old_file_and_leaves_no_temporary(tmp_path, monkeypatch):
    path = tmp_path / "record.json"
    path.write_text("old")
    monkeypatch.setattr(os, "write", SmallDisk(tmp_path, 10))
    with pytest.raises(OutputError, match=r"cannot write .*record\.json: disk full") as info:
        atomic.write_text(str(path), "a much longer new text than ten bytes")
    assert "\n" not in str(info.value)
    assert path.read_text() == "old" and os.listdir(tmp_path) == ["record.json"]


def test_a_temporary_of_a_dead_writer_is_removed_and_a_live_ones_is_kept(tmp_path):
    dead = int(subprocess.run(["python", "-c", "import os; print(os.getpid())"], capture_output=True,
                              text=True, check=True).stdout)
    stale, live = tmp_path / f".a.png.tmp-{dead}.png", tmp_path / f".b.png.tmp-{os.getpid()}.png"
    stale.write_bytes(b"x")
    live.write_bytes(b"x")
    assert atomic.remove_stale_temporaries(str(tmp_path)) == [str(stale)]
    assert os.listdir(tmp_path) == [live.name]


class Recorder:
    """The os calls of :func:`atomic.write_bytes`, each as (call, path): the file descriptors
    it opens are followed to their paths.  ``fail``: the call (e.g. "fsync") that raises EIO,
    ``on``: only for that path (None: any)."""

    CALLS = ("open", "write", "fstat", "fsync", "close", "replace")

    def __init__(self, monkeypatch, fail=None, on=None):
        self.calls, self.paths, self.fail, self.on = [], {}, fail, on
        self.real = {name: getattr(os, name) for name in self.CALLS}
        for name in self.CALLS:
            monkeypatch.setattr(os, name, self._wrap(name))

    def _wrap(self, name):
        real = self.real[name]

        def call(*args, **kwargs):
            path = str(args[0]) if name in ("open", "replace") else self.paths.get(args[0], "?")
            self.calls.append((name, path))
            if name == self.fail and (self.on is None or path == self.on):
                raise OSError(errno.EIO, os.strerror(errno.EIO))
            result = real(*args, **kwargs)
            if name == "open":
                self.paths[result] = path
            return result
        return call

    def sequence(self):
        """The calls with repeated writes folded into one."""
        return [c for k, c in enumerate(self.calls) if k == 0 or c != self.calls[k - 1] or c[0] != "write"]


def test_the_writer_writes_checks_the_size_flushes_renames_then_flushes_the_folder(tmp_path, monkeypatch):
    path, data = str(tmp_path / "f.bin"), bytes(range(256)) * 40
    tmp = atomic.temporary_path(path)
    recorder = Recorder(monkeypatch)
    atomic.write_bytes(path, data)
    monkeypatch.undo()
    assert recorder.sequence() == [("open", tmp), ("write", tmp), ("fstat", tmp), ("fsync", tmp), ("close", tmp),
                                   ("replace", tmp), ("open", str(tmp_path)), ("fsync", str(tmp_path)),
                                   ("close", str(tmp_path))]
    assert open(path, "rb").read() == data and os.listdir(tmp_path) == ["f.bin"]


@pytest.mark.parametrize("fail", ["write", "fstat", "fsync", "replace"])
def test_a_failure_at_any_step_before_the_rename_keeps_the_old_file_and_no_temporary(fail, tmp_path,
                                                                                    monkeypatch):
    path = tmp_path / "record.json"
    path.write_text("old")
    recorder = Recorder(monkeypatch, fail=fail, on=atomic.temporary_path(str(path)))
    with pytest.raises(OutputError, match=r"cannot write .*record\.json: .*nothing was written") as info:
        atomic.write_text(str(path), "new")
    monkeypatch.undo()
    assert "\n" not in str(info.value) and (fail, atomic.temporary_path(str(path))) in recorder.calls
    assert path.read_text() == "old" and os.listdir(tmp_path) == ["record.json"]


def test_a_folder_that_cannot_be_flushed_still_gets_the_whole_new_file(tmp_path, monkeypatch):
    path = tmp_path / "record.json"
    path.write_text("old")
    recorder = Recorder(monkeypatch, fail="fsync", on=str(tmp_path))
    atomic.write_text(str(path), "new")
    monkeypatch.undo()
    assert ("fsync", str(tmp_path)) in recorder.calls
    assert path.read_text() == "new" and os.listdir(tmp_path) == ["record.json"]


def test_a_write_that_says_it_wrote_bytes_it_did_not_is_caught_by_the_size_check(tmp_path, monkeypatch):
    """As a full disk under some file systems: every call reports its whole length, the file is shorter."""
    path = tmp_path / "flow.png"
    path.write_bytes(b"old")
    real = os.write
    monkeypatch.setattr(os, "write", lambda fd, data: (real(fd, bytes(memoryview(data).cast("B")[:-5])),
                                                       len(data))[1])
    with pytest.raises(OutputError, match=r"1019 of 1024 bytes reached the file"):
        atomic.write_bytes(str(path), bytes(1024))
    assert path.read_bytes() == b"old" and os.listdir(tmp_path) == ["flow.png"]


def test_the_temporary_of_a_writer_killed_before_its_rename_is_hidden_and_swept(tmp_path):
    path = str(tmp_path / "disp.png")
    script = ("import os, sys; from flow2stereo_tf import atomic\n"
              "os.replace = lambda *a: os._exit(9)  # killed between the fsync and the rename\n"
              "atomic.write_bytes(sys.argv[1], b'x' * 1000)")
    repo = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    assert subprocess.run([sys.executable, "-c", script, path], cwd=repo).returncode == 9
    left = os.listdir(tmp_path)
    assert len(left) == 1 and left[0].startswith(".disp.png.tmp-"), left  # hidden: no listing takes it
    assert atomic.remove_stale_temporaries(str(tmp_path)) == [str(tmp_path / left[0])]
    assert os.listdir(tmp_path) == []


WRITERS = ("config.ini", "record.json", "compute.json", "metrics.jsonl", "targets.zip", "flow.flo",
           "flow.png", "disp.png", "image.jpg", "disp.pfm", "image.png", "eval.json")


def write_one(name, path):
    """Write ``path`` with the project's writer of kind ``name``."""
    from flow2stereo_tf.atomic import write_json
    from flow2stereo_tf.config import Config
    from flow2stereo_tf.data import io
    from flow2stereo_tf.evaluation import tables
    from flow2stereo_tf.training.logs import MetricsFile
    from flow2stereo_tf.training.result import write_compute_choice
    from flow2stereo_tf.training.stage2.targets import write_targets_file
    from flow2stereo_tf.views import PAIRS

    rng = np.random.default_rng(0)
    flow = rng.normal(0, 5, (H, W, 2)).astype(np.float32)
    image = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    writers = {
        "config.ini": lambda: Config().to_ini(path),
        "record.json": lambda: write_json(path, {"x": list(range(500))}),
        "compute.json": lambda: write_compute_choice(os.path.dirname(path), Config().train, Config().train),
        "metrics.jsonl": lambda: MetricsFile(path, resume_step=20).close(),  # trims the lines after 20
        "targets.zip": lambda: write_targets_file(path, {q: flow for q in PAIRS},
                                                {q: np.ones((H, W, 1)) for q in PAIRS}),
        "flow.flo": lambda: io.write_flo(path, flow),
        "flow.png": lambda: io.write_flow_png(path, flow),
        "disp.png": lambda: io.write_disp_png(path, np.abs(flow[..., 0])),
        "image.jpg": lambda: io.write_image(path, image),
        "disp.pfm": lambda: io.write_pfm(path, flow[..., 0]),
        "image.png": lambda: io.write_image(path, image),
        "eval.json": lambda: tables.write_json(path, {"flow": {"EPE": list(range(300))}, "stereo": {}}),
    }
    writers[name]()


@pytest.mark.parametrize("name", WRITERS)
def test_every_writer_on_a_full_disk_raises_one_line_and_leaves_nothing_under_the_name(name, tmp_path,
                                                                                        monkeypatch):
    path = str(tmp_path / name)
    if name == "metrics.jsonl":  # the trim on resume rewrites a file that exists
        with open(path, "w", encoding="utf-8") as f:
            f.write("".join(json.dumps({"step": s, "loss": 0.5}) + "\n" for s in range(30)))
    before = open(path, "rb").read() if os.path.exists(path) else None
    monkeypatch.setattr(os, "write", SmallDisk(tmp_path, 100))
    with pytest.raises(OutputError, match="disk full") as info:
        write_one(name, path)
    assert "\n" not in str(info.value)
    after = open(path, "rb").read() if os.path.exists(path) else None
    assert after == before, f"{name}: the file under its final name changed"
    assert files_under(tmp_path) == ([name] if before is not None else [])  # no temporary either
    monkeypatch.undo()
    write_one(name, path)  # with room on the disk the same writer works
    assert os.path.getsize(path) > 0


# ------------------------------------------------------------------ the commands
@pytest.fixture(scope="module")
def model_dir(tmp_path_factory):
    from flow2stereo_tf.config import Config
    from flow2stereo_tf.networks.model_io import build_model, save_model

    tf.keras.utils.set_random_seed(0)
    model = build_model(Config())
    model([tf.zeros([1, H, W, 3]), tf.zeros([1, H, W, 3])])
    return save_model(model, Config(), str(tmp_path_factory.mktemp("model") / "model"))


def write_video(folder, frames=4):
    rng = np.random.default_rng(1)
    for t in range(frames):
        for side in ("left", "right"):
            os.makedirs(os.path.join(folder, side), exist_ok=True)
            image = cv2.GaussianBlur(rng.integers(0, 256, (H, W, 3), dtype=np.uint8), (0, 0), 2)
            cv2.imwrite(os.path.join(folder, side, f"{t:02d}.png"), image)
    return str(folder)


def assert_every_file_is_whole(out):
    """Each output under its final name reads back completely (a cut PNG has no IEND chunk)."""
    from flow2stereo_tf.data.image_files import image_header
    from flow2stereo_tf.data.io import read_disp_png, read_flo, read_flow_png
    for name in files_under(out):
        path = os.path.join(out, name)
        if name.endswith(".flo"):
            assert read_flo(path).shape == (H, W, 2)
        elif name.startswith("flow" + os.sep):
            assert read_flow_png(path)[0].shape == (H, W, 2)
        elif name.startswith("disparity" + os.sep):
            assert read_disp_png(path)[0].shape == (H, W)
        elif name.endswith(".png"):
            assert image_header(path).height == H and cv2.imread(path) is not None, name


def one_error_line(err, command):
    lines = [ln for ln in err.splitlines() if ln.startswith("flow2stereo ")]
    assert "Traceback" not in err and len(lines) == 1, err
    assert lines[0].startswith(f"flow2stereo {command}: error: ") and "disk full" in lines[0], lines[0]
    return lines[0]


def test_predict_on_a_full_disk_exits_2_and_a_rerun_completes_every_frame(model_dir, tmp_path, capsys,
                                                                          monkeypatch):
    from flow2stereo_tf.cli import main
    video = write_video(tmp_path / "video")
    out = tmp_path / "out"
    argv = ["predict", video, "--checkpoint", model_dir, "--out", str(out), "--no-progress",
            "--precision", "float32"]
    with monkeypatch.context() as patch:
        patch.setattr(os, "write", SmallDisk(out, 300_000))  # about two and a half frames
        assert main(argv) == 2
    one_error_line(capsys.readouterr().err, "predict")
    assert_every_file_is_whole(str(out))
    assert len(os.listdir(out / "disparity")) < 4  # the disk did fill
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "wrote" in printed and "of 4" in printed
    assert len(os.listdir(out / "disparity")) == 4 and len(os.listdir(out / "flow")) == 6
    assert_every_file_is_whole(str(out))


def _teacher_targets_argv(model_dir, root, out):
    return ["generate-targets", "--checkpoint", model_dir, "--config", os.path.join(
        os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "configs", "synthetic_tiny.ini"),
        "--set", "data.dataset=folders", "--set", f"data.root={root}", "--out", str(out), "--no-progress"]


def test_generate_targets_on_a_full_disk_says_so_in_one_line(model_dir, tmp_path, capsys, monkeypatch):
    from flow2stereo_tf.cli import main
    video = write_video(tmp_path / "video", frames=2)
    out = tmp_path / "targets"
    monkeypatch.setattr(os, "write", SmallDisk(out, 20_000))
    assert main(_teacher_targets_argv(model_dir, video, out)) == 2
    one_error_line(capsys.readouterr().err, "generate-targets")
    assert files_under(out) == []


@pytest.fixture
def tmpfs(tmp_path):
    """A tmpfs of 8 MB, ``remount(size)`` to resize it; skips where mounting is not permitted."""
    folder = tmp_path / f"disk-{uuid.uuid4().hex[:6]}"
    folder.mkdir()
    try:
        mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=8m", "tmpfs", str(folder)],
                                 capture_output=True, text=True)
    except OSError as e:
        pytest.skip(f"cannot run mount: {e}")
    if mounted.returncode != 0:
        pytest.skip(f"mounting a tmpfs is not permitted here: {mounted.stderr.strip()}")

    def remount(size):
        subprocess.run(["mount", "-o", f"remount,size={size}", str(folder)], check=True)

    def used():
        stat = os.statvfs(folder)
        return (stat.f_blocks - stat.f_bfree) * stat.f_frsize

    try:
        yield folder, remount, used
    finally:
        subprocess.run(["umount", "-l", str(folder)], check=False)


def test_predict_and_generate_targets_on_a_real_full_disk(model_dir, tmp_path, tmpfs, capsys):
    """As reported: a tmpfs too small for 4 frames of 64x192 (here 60 % of what they take)."""
    from flow2stereo_tf.cli import main
    disk, remount, used = tmpfs
    video = write_video(tmp_path / "video")
    out = disk / "out"
    argv = ["predict", video, "--checkpoint", model_dir, "--out", str(out), "--no-progress",
            "--precision", "float32"]
    assert main(argv) == 0
    need = used()
    shutil.rmtree(out)
    remount(f"{int(0.6 * need) // 4096 * 4096}")
    capsys.readouterr()
    assert main(argv) == 2
    one_error_line(capsys.readouterr().err, "predict")
    assert_every_file_is_whole(str(out))
    remount("8m")
    assert main(argv) == 0
    capsys.readouterr()
    assert len(os.listdir(out / "disparity")) == 4 and len(os.listdir(out / "disparity_color")) == 4
    assert_every_file_is_whole(str(out))
    shutil.rmtree(out)
    remount("40k")
    assert main(_teacher_targets_argv(model_dir, video, disk / "targets")) == 2
    one_error_line(capsys.readouterr().err, "generate-targets")
    assert files_under(disk) == []
