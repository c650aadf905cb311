"""Reliability of stage-1 training with the real model, data pipeline and losses (64x128, 4 steps).

Three training processes run on one tiny 4-view world, two at a time:

* U: ``flow2stereo train`` for 4 steps, never interrupted;
* K: the same config, paused by a test hook before its 4th update (after ckpt-2)
  and then SIGKILLed by this test;
* R: ``flow2stereo train --out K`` restarted on K's folder.

Facts checked: R resumes at step 2 with the restored Adam state and the right
learning rate (decay_steps = 3, so the 4th update uses lr0 / 2); U and K (two
independent deterministic runs) logged identical losses; the resumed K+R run
equals U in every logged loss and in the final weights.
"""
import json
import os
import signal
import subprocess
import sys
import textwrap
import time

import cv2
import numpy as np
import pytest
import tensorflow as tf

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
LR0 = 1e-4
OVERRIDES = ["train.steps=4", "train.checkpoint_every=2", "train.keep_checkpoints=5",
             "train.log_every=1", "train.image_summary_every=2", "train.decay_steps=3",
             "train.deterministic=true", "train.seed=0", "data.crop_height=64", "data.crop_width=128"]
TERMS = ("loss", "photometric", "quadrilateral", "triangle", "lr")


def make_tiny_world(root, size=(72, 144), frames=21, seed=0):
    """A KITTI-2015-layout multi-view tree of smooth random textures that translate over time.

    Independent of the synthetic renderer on purpose: these tests are about the loop.
    """
    rng = np.random.default_rng(seed)
    h, w = size
    base = cv2.GaussianBlur(rng.random((h + 40, w + 80, 3)).astype(np.float32), (0, 0), 2.0)
    base = (base - base.min()) / (base.max() - base.min())
    for cam, shift in (("image_2", 0), ("image_3", 5)):
        folder = os.path.join(root, "data_scene_flow_multiview", "training", cam)
        os.makedirs(folder, exist_ok=True)
        for t in range(frames):
            x0, y0 = 20 + shift + t % 6, 10 + t % 4
            crop = (base[y0:y0 + h, x0:x0 + w] * 255).astype(np.uint8)
            cv2.imwrite(os.path.join(folder, f"000000_{t:02d}.png"), crop)
    return root


def cli(*args):
    return [sys.executable, "-m", "flow2stereo_tf.cli", "train", "--no-progress", *args]


PAUSING_TRAINER = textwrap.dedent("""
    import os, sys, time
    from flow2stereo_tf.config import Config
    from flow2stereo_tf.training.loop import train
    from flow2stereo_tf.cli.train import resolve_config
    ini, out, marker, pause_at = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
    config = resolve_config(ini, None, sys.argv[5:], None)

    def pause(step, batch):
        if step == pause_at:  # after the checkpoint of the previous steps
            open(marker, "w").close()
            time.sleep(3600)  # the test SIGKILLs us here
        return batch

    train(config, out, batch_hook=pause, progress=False)
""")


def read_metrics(out):
    with open(os.path.join(out, "metrics.jsonl"), encoding="utf-8") as f:
        return [json.loads(line) for line in f]


def ckpt_value(prefix, name):
    return tf.train.load_checkpoint(prefix).get_tensor(name)


def model_weights(path):
    """Weights as the lead's load_model reads them from our run folder / checkpoint prefix."""
    from flow2stereo_tf.networks.model_io import load_model
    return [w.numpy() for w in load_model(path).weights]


def _wait(proc, name, timeout):
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
        pytest.fail(f"{name} timed out\n{out}\n{err[-3000:]}")
    assert proc.returncode == 0, f"{name} failed ({proc.returncode})\n{out}\n{err[-3000:]}"
    return out


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    base = tmp_path_factory.mktemp("reliability")
    world = make_tiny_world(str(base / "world"))
    ini = os.path.join(REPO, "configs", "synthetic_tiny.ini")
    overrides = OVERRIDES + [f"data.root={world}"]
    sets = [a for o in overrides for a in ("--set", o)]
    u_dir, k_dir = str(base / "U"), str(base / "K")
    marker = str(base / "paused")
    env = dict(os.environ, TF_CPP_MIN_LOG_LEVEL="2")
    pipe = dict(stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO, env=env)
    killed = subprocess.Popen([sys.executable, "-c", PAUSING_TRAINER, ini, k_dir, marker, "3",
                               *overrides], **pipe)
    whole = subprocess.Popen(cli("--config", ini, "--out", u_dir, *sets), **pipe)
    deadline = time.time() + 300
    while not os.path.exists(marker):
        if killed.poll() is not None:
            pytest.fail(f"the run to be killed ended early:\n{killed.stderr.read()[-3000:]}")
        if time.time() > deadline:
            killed.kill()
            pytest.fail("the run to be killed never reached its pause")
        time.sleep(0.2)
    os.kill(killed.pid, signal.SIGKILL)
    killed.wait(30)
    at_kill = {
        "returncode": killed.returncode,
        "latest": tf.train.latest_checkpoint(os.path.join(k_dir, "checkpoints")),
        "metrics": read_metrics(k_dir),
    }
    restarted = subprocess.Popen(cli("--out", k_dir), **pipe)
    r_out = _wait(restarted, "the restarted run", 400)
    _wait(whole, "the uninterrupted run", 400)
    return {"U": u_dir, "K": k_dir, "at_kill": at_kill, "restart_stdout": r_out, "world": world}


@pytest.mark.slow  # a long training / benchmark / conversion: CI's slow step
def test_sigkill_then_restart_resumes_with_the_right_step_and_lr(runs):
    at_kill = runs["at_kill"]
    assert at_kill["returncode"] == -signal.SIGKILL
    assert at_kill["latest"].endswith("ckpt-2")
    assert [r["step"] for r in at_kill["metrics"]] == [1, 2, 3]  # step 3 ran but was not saved
    assert "trained steps 2 -> 4" in runs["restart_stdout"]
    latest = tf.train.latest_checkpoint(os.path.join(runs["K"], "checkpoints"))
    assert latest.endswith("ckpt-4")
    assert ckpt_value(latest, "step/.ATTRIBUTES/VARIABLE_VALUE") == 4
    # Adam's own counter continued from the restored state (2 + 2), not from 0.
    assert ckpt_value(latest, "optimizer/_iterations/.ATTRIBUTES/VARIABLE_VALUE") == 4
    # Update 3 (0-based) is past decay_steps = 3: lr halved, in the log and in the optimizer.
    rows = read_metrics(runs["K"])
    assert [r["step"] for r in rows] == [1, 2, 3, 4]
    assert [r["lr"] for r in rows] == [LR0, LR0, LR0, LR0 / 2]
    assert ckpt_value(latest, "optimizer/_learning_rate/.ATTRIBUTES/VARIABLE_VALUE") == np.float32(LR0 / 2)


@pytest.mark.slow  # a long training / benchmark / conversion: CI's slow step
def test_two_deterministic_runs_give_identical_losses(runs):
    u = read_metrics(runs["U"])
    k = runs["at_kill"]["metrics"]  # K before the kill: an independent process
    assert len(k) == 3
    for a, b in zip(u, k):
        assert {t: a[t] for t in TERMS} == {t: b[t] for t in TERMS}
    assert all(np.isfinite(r["loss"]) and r["loss"] > 0 for r in u)


@pytest.mark.slow  # a long training / benchmark / conversion: CI's slow step
def test_resumed_run_equals_the_uninterrupted_run(runs):
    u, k = read_metrics(runs["U"]), read_metrics(runs["K"])
    assert [[r[t] for t in TERMS] for r in u] == [[r[t] for t in TERMS] for r in k]
    wu = model_weights(runs["U"])  # the run folder: its latest checkpoint, ckpt-4
    wk = model_weights(runs["K"])
    assert len(wu) == len(wk) > 50
    for a, b in zip(wu, wk):
        np.testing.assert_array_equal(a, b)
    # ... and training moved the weights at all.
    w2 = model_weights(os.path.join(runs["U"], "checkpoints", "ckpt-2"))
    assert any(not np.array_equal(a, b) for a, b in zip(w2, wu))


@pytest.mark.slow  # a long training / benchmark / conversion: CI's slow step
def test_run_folder_has_config_metrics_and_tensorboard_images(runs):
    from flow2stereo_tf.config import Config
    cfg = Config.from_ini(os.path.join(runs["U"], "config.ini"))
    assert (cfg.train.steps, cfg.train.decay_steps, cfg.data.root) == (4, 3, runs["world"])
    assert Config.from_ini(os.path.join(runs["K"], "config.ini")) == cfg
    logs = os.path.join(runs["U"], "logs")
    tags = set()
    for f in os.listdir(logs):
        for e in tf.compat.v1.train.summary_iterator(os.path.join(logs, f)):
            tags.update(v.tag for v in e.summary.value)
    assert {"loss/loss", "loss/photometric", "loss/quadrilateral", "loss/triangle", "lr",
            "images/flow_1_3", "images/disparity_1_2"} <= tags


@pytest.mark.slow  # a long training / benchmark / conversion: CI's slow step
def test_a_nan_input_makes_the_teacher_loss_non_finite(runs):
    """The NaN guard (tests/test_train.py) keys on a non-finite loss; the real teacher produces one."""
    from flow2stereo_tf.config import Config
    from flow2stereo_tf.training.tasks.teacher import TeacherTask
    cfg = Config.from_ini(os.path.join(runs["U"], "config.ini"))
    task = TeacherTask(cfg)
    model = task.build_model()
    batch = next(iter(task.dataset(0, 1)))
    clean = task.per_example_losses(model, batch, task.phase(0), 1)["total"].numpy()
    assert np.all(np.isfinite(clean))
    poisoned = dict(batch, image_2=batch["image_2"] * np.nan)
    bad = task.per_example_losses(model, poisoned, task.phase(0), 1)["total"].numpy()
    assert not np.any(np.isfinite(bad))
