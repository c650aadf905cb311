"""A run folder survives a second writer, Ctrl-C, SIGTERM and a writer killed mid-save.

Real processes: a holder of the lock in a subprocess, and toy trainings in subprocesses that
the test sends signals at a step it fixes itself (the training hook waits there until the
signal has arrived, so nothing depends on timing).  Each outcome is checked against facts
the test set up: the pid it started, the step it stopped at, the folder it left behind."""
import errno
import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest
import tensorflow as tf
from test_train import ToyTask, checkpoint_steps, checkpoint_value, read_metrics, run_toy, toy_config
from test_train_reliability import make_tiny_world

from flow2stereo_tf import folder_lock
from flow2stereo_tf.cli import main
from flow2stereo_tf.errors import RunFolderInUse
from flow2stereo_tf.storage.names import LOCK_FILENAME
from flow2stereo_tf.training.loop import train

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
HERE = os.path.dirname(os.path.abspath(__file__))
STEP = "step/.ATTRIBUTES/VARIABLE_VALUE"
ENV = dict(os.environ, TF_CPP_MIN_LOG_LEVEL="2", PYTHONPATH=os.pathsep.join([REPO, HERE]))

HOLDER = textwrap.dedent("""
    import sys, time
    from flow2stereo_tf.folder_lock import lock_folder
    lock = lock_folder(sys.argv[1], "train.lock", print)
    print("locked", flush=True)
    time.sleep(600)
""")

# A toy training that pauses before update PAUSE (0-based) until the first signal has come
# (the loop's handler then gives SIGINT / SIGTERM back their default action), and with
# "hold" pauses on after it, for a second signal.
SIGNALLED_TRAINER = textwrap.dedent("""
    import os, signal, sys, time
    from test_train import ToyTask, toy_config
    from flow2stereo_tf.errors import TrainingInterrupted
    from flow2stereo_tf.training.loop import train
    out, marker, pause, mode, signame = sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4], sys.argv[5]
    sig = getattr(signal, signame)
    # As in a terminal: a shell running this suite in the background starts its children with
    # SIGINT ignored, and the loop rightly never takes over an ignored signal.
    signal.signal(signal.SIGINT, signal.default_int_handler)

    def hook(step, batch):
        if step == pause:
            open(marker, "w").close()
            while signal.getsignal(sig) is not signal.SIG_DFL:
                time.sleep(0.02)
            if mode == "hold":
                open(marker + ".again", "w").close()
                time.sleep(600)
        return batch

    cfg = toy_config(steps=40, checkpoint_every=0)
    try:
        train(cfg, out, task=ToyTask(cfg), progress=False, batch_hook=hook)
    except TrainingInterrupted as e:
        print(f"INTERRUPTED {e.step} {e.checkpoint} {e}", flush=True)
        sys.exit(128 + e.signal_number)
""")


def _start(code, *args):
    return subprocess.Popen([sys.executable, "-c", code, *map(str, args)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=REPO, env=ENV)


def _wait_for(path, proc, timeout=120):
    deadline = time.time() + timeout
    while not os.path.exists(path):
        if proc.poll() is not None:
            pytest.fail(f"the subprocess ended early ({proc.returncode}):\n{proc.stderr.read()[-3000:]}")
        if time.time() > deadline:
            proc.kill()
            pytest.fail(f"the subprocess never wrote {path}")
        time.sleep(0.05)


def _held_lock(folder):
    holder = _start(HOLDER, folder)
    line = holder.stdout.readline()
    assert line.strip() == "locked", (line, holder.stderr.read() if holder.poll() is not None else "")
    return holder


# ------------------------------------------------------------------ one writer per run folder
def test_a_second_train_into_a_held_run_folder_is_refused_naming_the_holder(tmp_path, capsys):
    out = str(tmp_path / "run")
    world = make_tiny_world(str(tmp_path / "world"))
    holder = _held_lock(out)
    try:
        argv = ["train", "--no-progress", "--config", os.path.join(REPO, "configs", "synthetic_tiny.ini"),
                "--out", out, "--set", f"data.root={world}"]
        assert main(argv) == 2
        errors = [ln for ln in capsys.readouterr().err.splitlines() if "error" in ln]
        assert len(errors) == 1 and f"run folder {out} is in use by pid {holder.pid}" in errors[0], errors
        assert sorted(os.listdir(out)) == [LOCK_FILENAME]  # nothing of the run was touched
        with pytest.raises(RunFolderInUse, match=f"pid {holder.pid}"):
            run_toy(out, toy_config(steps=2))
    finally:
        holder.kill()
        holder.communicate()
    # The holder died by SIGKILL, its text still in the file: the next run takes over and says so.
    logs = []
    result = train(toy_config(steps=2), out, task=ToyTask(toy_config(steps=2)), progress=False,
                   log=logs.append)
    assert result.final_step == 2
    taken = [m for m in logs if "taking over" in m]
    assert len(taken) == 1 and f"pid {holder.pid}" in taken[0], logs
    # A run that ended normally released the folder: the next one starts without a word about it.
    logs.clear()
    train(toy_config(steps=3), out, task=ToyTask(toy_config(steps=3)), progress=False, log=logs.append)
    assert not [m for m in logs if "taking over" in m or "in use" in m], logs


def test_in_one_process_a_second_lock_is_refused_and_release_frees_it(tmp_path):
    folder = str(tmp_path / "run")
    first = folder_lock.lock_folder(folder, LOCK_FILENAME, lambda m: None, RunFolderInUse)
    with pytest.raises(RunFolderInUse, match=f"pid {os.getpid()}"):
        folder_lock.lock_folder(folder, LOCK_FILENAME, lambda m: None, RunFolderInUse)
    first.release()
    with folder_lock.lock_folder(folder, LOCK_FILENAME, lambda m: None, RunFolderInUse):
        pass
    assert open(os.path.join(folder, LOCK_FILENAME)).read() == ""


def _dead_pid():
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


@pytest.mark.parametrize("flock", ["works", "unsupported"])
def test_a_lock_left_by_a_dead_pid_is_stale_and_a_live_one_holds(tmp_path, monkeypatch, flock):
    if flock == "unsupported":  # e.g. a network mount: the recorded pid decides
        def no_flock(fd, op):
            raise OSError(errno.ENOLCK, "No locks available")
        monkeypatch.setattr(folder_lock.fcntl, "flock", no_flock)
    folder = tmp_path / "run"
    folder.mkdir()
    lock_file = folder / LOCK_FILENAME
    host = folder_lock.socket.gethostname()
    dead = _dead_pid()
    lock_file.write_text(folder_lock.holder_text(dead, host, time.time() - 60))
    logs = []
    with folder_lock.lock_folder(str(folder), LOCK_FILENAME, logs.append, RunFolderInUse):
        assert str(os.getpid()) in lock_file.read_text()
    assert len(logs) == 1 and f"pid {dead}" in logs[0] and "no longer running" in logs[0], logs
    if flock == "unsupported":
        sleeper = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
        try:
            lock_file.write_text(folder_lock.holder_text(sleeper.pid, host, time.time()))
            with pytest.raises(RunFolderInUse, match=f"pid {sleeper.pid}"):
                folder_lock.lock_folder(str(folder), LOCK_FILENAME, logs.append, RunFolderInUse)
            lock_file.write_text(folder_lock.holder_text(dead, "another-host", time.time()))
            with pytest.raises(RunFolderInUse, match="another-host"):  # cannot be checked from here
                folder_lock.lock_folder(str(folder), LOCK_FILENAME, logs.append, RunFolderInUse)
        finally:
            sleeper.kill()
            sleeper.wait()


# ------------------------------------------------------------------ unfinished saves
def test_a_resumed_run_removes_the_temp_folders_of_dead_writers(tmp_path):
    run_toy(tmp_path, toy_config(steps=2))
    ckpt = tmp_path / "checkpoints"
    temp = ckpt / "ckpt-3_temp"  # what a kill -9 during the save of step 3 leaves
    temp.mkdir()
    (temp / "part-00000-of-00001.data-00000-of-00001").write_bytes(b"x" * 4096)
    unrelated = ckpt / "notes_temp"
    unrelated.mkdir()
    logs = []
    result = train(toy_config(steps=4), str(tmp_path), task=ToyTask(toy_config(steps=4)),
                   progress=False, log=logs.append)
    assert result.start_step == 2 and result.final_step == 4
    assert not temp.exists() and unrelated.is_dir()
    assert any(str(temp) in m and "unfinished save" in m for m in logs), logs


def test_the_temp_folder_of_a_live_writer_is_left_alone(tmp_path):
    run_toy(tmp_path, toy_config(steps=2))
    temp = tmp_path / "checkpoints" / "ckpt-3_temp"
    temp.mkdir()
    holder = _held_lock(str(tmp_path))
    try:
        with pytest.raises(RunFolderInUse):
            run_toy(tmp_path, toy_config(steps=4))
        assert temp.is_dir()
    finally:
        holder.kill()
        holder.communicate()


# ------------------------------------------------------------------ Ctrl-C and SIGTERM
@pytest.mark.parametrize("signame", ["SIGINT", "SIGTERM"])
def test_a_signal_saves_the_steps_done_and_says_where(tmp_path, signame):
    out, marker = tmp_path / "run", tmp_path / "paused"
    proc = _start(SIGNALLED_TRAINER, out, marker, 3, "save", signame)
    _wait_for(str(marker), proc)
    proc.send_signal(getattr(signal, signame))
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 128 + getattr(signal, signame), stderr[-3000:]
    # Update 3 (0-based), under way when the signal came, finished: 4 steps, saved as ckpt-4.
    line = [ln for ln in stdout.splitlines() if ln.startswith("INTERRUPTED")]
    assert len(line) == 1 and line[0].startswith("INTERRUPTED 4 ") and "ckpt-4" in line[0], stdout
    assert f"{signame} received" in stderr
    assert checkpoint_steps(out) == [4]  # checkpoint_every = 0: nothing was saved before
    assert checkpoint_value(str(out / "checkpoints" / "ckpt-4"), STEP) == 4
    assert [r["step"] for r in read_metrics(out)] == [1, 2, 3, 4]
    resumed = run_toy(out, toy_config(steps=6, checkpoint_every=0))
    assert (resumed.start_step, resumed.final_step) == (4, 6)


def test_a_second_ctrl_c_stops_at_once_without_saving(tmp_path):
    out, marker = tmp_path / "run", tmp_path / "paused"
    proc = _start(SIGNALLED_TRAINER, out, marker, 3, "hold", "SIGINT")
    _wait_for(str(marker), proc)
    proc.send_signal(signal.SIGINT)
    _wait_for(str(marker) + ".again", proc)  # the first one was seen; the run is still inside step 4
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == -signal.SIGINT, (proc.returncode, stderr[-3000:])
    assert "INTERRUPTED" not in stdout
    assert not os.path.isdir(out / "checkpoints") or not tf.train.get_checkpoint_state(
        str(out / "checkpoints"))


def test_a_program_embedding_train_gets_its_own_signal_handlers_back(tmp_path):
    """After a run that finished and after one stopped by SIGINT, the handlers the caller had
    installed are back (not the default action), and they are the ones a later signal reaches."""
    seen = []

    def custom(signum, frame):
        seen.append(signum)

    before = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        for sig in before:
            signal.signal(sig, custom)
        run_toy(tmp_path / "finished", toy_config(steps=2, checkpoint_every=0))
        assert signal.getsignal(signal.SIGINT) is custom and signal.getsignal(signal.SIGTERM) is custom

        def ctrl_c_at_step_1(step, batch):
            if step == 1:
                signal.raise_signal(signal.SIGINT)  # the loop's handler takes it, not ours
            return batch

        with pytest.raises(KeyboardInterrupt) as info:
            run_toy(tmp_path / "stopped", toy_config(steps=6, checkpoint_every=0), batch_hook=ctrl_c_at_step_1)
        assert info.value.step == 2 and seen == []
        assert signal.getsignal(signal.SIGINT) is custom and signal.getsignal(signal.SIGTERM) is custom
        signal.raise_signal(signal.SIGINT)
        signal.raise_signal(signal.SIGTERM)
        assert seen == [signal.SIGINT, signal.SIGTERM]
    finally:
        for sig, handler in before.items():
            signal.signal(sig, handler)
