"""[train] strategy = multi_worker: the pure pieces (fast) and two real workers on loopback (slow).

The slow test runs tools/experiments/multi_worker.py: a one-process run, a two-worker run, and a
two-worker run whose worker 1 is killed and which is then restarted, and one whose worker 1 is
frozen (several minutes of CPU).
"""
import json
import os
import subprocess
import sys
import tempfile
import textwrap
import types

import numpy as np
import pytest
import tensorflow as tf
from test_train import ToyTask, toy_config

from flow2stereo_tf.cli import main as cli_main
from flow2stereo_tf.config import Config
from flow2stereo_tf.errors import ConfigError
from flow2stereo_tf.training.distribute import (
    WorkerLost,
    checkpoint_dirs,
    lost_worker_message,
    make_strategy,
    tf_config,
    weights_digest,
)
from flow2stereo_tf.training.loop import train

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


# ------------------------------------------------------------------ TF_CONFIG
def test_tf_config_lists_the_cluster_and_this_task():
    workers = ["127.0.0.1:20001", "127.0.0.1:20002"]
    assert json.loads(tf_config(workers, 1)) == {
        "cluster": {"worker": ["127.0.0.1:20001", "127.0.0.1:20002"]},
        "task": {"type": "worker", "index": 1}}
    for bad in (-1, 2):
        with pytest.raises(ConfigError, match="not in a cluster of 2"):
            tf_config(workers, bad)


def _worker(task_type, task_id):
    return types.SimpleNamespace(cluster_resolver=types.SimpleNamespace(task_type=task_type, task_id=task_id))


def test_only_the_chief_writes_the_run_folder_and_every_worker_reads_it(tmp_path, monkeypatch):
    monkeypatch.setenv("TF_CONFIG", tf_config(["127.0.0.1:1", "127.0.0.1:2"], 1))
    run = str(tmp_path / "run" / "checkpoints")
    assert checkpoint_dirs(run, _worker("worker", 0)) == (run, run)
    read, write = checkpoint_dirs(run, _worker("worker", 1))
    assert read == run
    assert not write.startswith(str(tmp_path)) and write.startswith(tempfile.gettempdir())
    assert os.path.basename(os.path.dirname(write)) == f"flow2stereo_worker_1_{os.getpid()}"
    assert not os.path.exists(write)  # made by the first save, not before


# ------------------------------------------------------------------ the config key
def test_collective_timeout_is_a_typed_validated_key():
    assert Config().train.collective_timeout_s == 0.0
    assert Config().override({"train.collective_timeout_s": "45"}).train.collective_timeout_s == 45.0
    with pytest.raises(ConfigError, match="collective_timeout_s"):
        Config().override({"train.collective_timeout_s": "soon"})
    for bad in (-1.0, float("nan"), float("inf")):
        with pytest.raises(ConfigError, match="collective_timeout_s"):
            make_strategy("default", bad)
    assert make_strategy("default", 0.0) is tf.distribute.get_strategy()


@pytest.mark.slow  # a long training / benchmark / conversion: CI's slow step
def test_the_timeout_reaches_multi_worker_mirrored_strategy():
    """A one-worker cluster on loopback (MultiWorkerMirroredStrategy must start before any other
    TensorFlow work, hence a subprocess): the key's seconds, and 0 as no limit."""
    script = textwrap.dedent("""
        import os, socket, sys
        from flow2stereo_tf.training.distribute import make_strategy, tf_config
        s = socket.socket(); s.bind(("127.0.0.1", 0)); port = s.getsockname()[1]; s.close()
        os.environ["TF_CONFIG"] = tf_config([f"127.0.0.1:{port}"], 0)
        strategy = make_strategy("multi_worker", float(sys.argv[1]))
        import tensorflow as tf
        print("timeout", strategy.extended._communication_options.timeout_seconds,
              isinstance(strategy, tf.distribute.MultiWorkerMirroredStrategy))
    """)
    for seconds, shown in (("45", "45.0"), ("0", "None")):
        proc = subprocess.run([sys.executable, "-c", script, seconds], capture_output=True, text=True,
                              timeout=300, cwd=REPO, env={**os.environ, "TF_CPP_MIN_LOG_LEVEL": "2"})
        assert f"timeout {shown} True" in proc.stdout, proc.stdout + proc.stderr[-2000:]


def test_cli_refuses_a_negative_timeout_in_one_line_before_writing(tmp_path, capsys):
    out = tmp_path / "run"
    code = cli_main(["train", "--config", os.path.join(REPO, "configs", "synthetic_tiny.ini"),
                     "--out", str(out), "--no-progress", "--set", f"data.root={tmp_path}",
                     "--set", "train.deterministic=false", "--set", "train.collective_timeout_s=-5"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert err[-1].startswith("flow2stereo train: error: [train] collective_timeout_s = -5.0")
    assert not out.exists()


# ------------------------------------------------------------------ a lost worker
def test_lost_worker_message_names_the_cause_and_the_checkpoint():
    timeout = tf.errors.DeadlineExceededError(None, None, "Collective ops is aborted by: timed out\n(after 30s)")
    line = lost_worker_message(timeout, 30.0, "/runs/a/checkpoints/ckpt-4")
    assert "\n" not in line
    assert "within [train] collective_timeout_s = 30 s" in line
    assert "DeadlineExceededError: Collective ops is aborted by: timed out (after 30s)" in line
    assert "/runs/a/checkpoints/ckpt-4 is where a restart resumes" in line
    gone = lost_worker_message(tf.errors.UnavailableError(None, None, "peer down"), 0.0, None)
    assert "unreachable or stopped" in gone and "no checkpoint had been written yet" in gone


def test_lost_worker_message_drops_the_graph_stack_and_grpc_details():
    # The shape of TF's text after a worker was SIGSTOPped (heartbeats stopped), abridged.
    text = ("Graph execution error:\n\nDetected at node fused_adam/CollectiveReduceV2 defined at "
            "(most recent call last):\n  File \"<frozen runpy>\", line 198, in _run_module_as_main\n\n"
            "{{function_node __wrapped__CollectiveReduceV2}} Collective ops is aborted by: The following "
            "tasks are unhealthy (stopped sending heartbeats):\n/job:worker/replica:0/task:1\n"
            "\t [[{{node fused_adam/CollectiveReduceV2}}]] [Op:__inference_train_step_5623]\n"
            "Additional GRPC error information from remote target /job:worker/replica:0/task:1")
    line = lost_worker_message(tf.errors.UnavailableError(None, None, text), 60.0, "/r/ckpt-2")
    assert ("(UnavailableError: Collective ops is aborted by: The following tasks are unhealthy "
            "(stopped sending heartbeats): /job:worker/replica:0/task:1); the last checkpoint /r/ckpt-2") in line


def test_a_failed_collective_stops_training_with_worker_lost(tmp_path):
    cfg = toy_config(steps=6, checkpoint_every=2)

    def peer_gone(step, batch):
        if step == 3:
            raise tf.errors.UnavailableError(None, None, "cluster check alive failed, worker 1 is down")
        return batch

    with pytest.raises(WorkerLost) as info:
        train(cfg, str(tmp_path / "run"), task=ToyTask(cfg), progress=False, log=lambda m: None,
              batch_hook=peer_gone)
    assert f"{tmp_path / 'run' / 'checkpoints' / 'ckpt-2'} is where a restart resumes" in str(info.value)
    assert "worker 1 is down" in str(info.value)


# ------------------------------------------------------------------ the weights digest
def test_weights_digest_sees_one_ulp_and_the_shape():
    a = [tf.Variable(np.arange(6, dtype=np.float32).reshape(2, 3)), tf.Variable([1.0])]
    same = [tf.Variable(np.arange(6, dtype=np.float32).reshape(2, 3)), tf.Variable([1.0])]
    assert weights_digest(a) == weights_digest(same)
    bumped = np.arange(6, dtype=np.float32).reshape(2, 3)
    bumped[1, 2] = np.nextafter(bumped[1, 2], np.float32(10))
    assert weights_digest([tf.Variable(bumped), a[1]]) != weights_digest(a)
    reshaped = [tf.Variable(np.arange(6, dtype=np.float32).reshape(3, 2)), a[1]]
    assert weights_digest(reshaped) != weights_digest(a)


def test_each_run_writes_its_result_file_with_the_digest_only_when_asked(tmp_path, monkeypatch):
    """train() writes what it did (steps, checkpoints, where it resumed) to a JSON file that
    another process reads; the weights are hashed only when asked."""
    from flow2stereo_tf.training import loop

    def result_of(out, cfg, **kw):
        train(cfg, str(out), task=ToyTask(cfg), progress=False, log=lambda m: None, **kw)
        with open(kw.get("result_file") or out / "train_result.json", encoding="utf-8") as f:
            return json.load(f)

    whole = result_of(tmp_path / "a", toy_config(steps=4), weights_digest=True)
    ckpt = str(tmp_path / "a" / "checkpoints" / "ckpt-4")
    assert {k: v for k, v in whole.items() if k != "weights_sha256"} == {
        "start_step": 0, "resumed_from": None, "final_step": 4, "last_checkpoint": ckpt,
        "worker": ["chief", 0]}
    assert len(whole["weights_sha256"]) == 64
    half = result_of(tmp_path / "b", toy_config(steps=2), weights_digest=True)
    assert half["final_step"] == 2 and half["weights_sha256"] != whole["weights_sha256"]
    other = str(tmp_path / "elsewhere" / "b.json")
    resumed = result_of(tmp_path / "b", toy_config(steps=4), weights_digest=True, result_file=other)
    assert resumed["start_step"] == 2 and resumed["final_step"] == 4
    assert resumed["resumed_from"] == str(tmp_path / "b" / "checkpoints" / "ckpt-2")
    assert resumed["weights_sha256"] == whole["weights_sha256"]  # resumed = uninterrupted
    seed1 = result_of(tmp_path / "c", toy_config(steps=4, seed=1), weights_digest=True)
    assert seed1["weights_sha256"] != whole["weights_sha256"]

    def no_hashing(variables):
        raise AssertionError("the weights were hashed without being asked")
    monkeypatch.setattr(loop, "weights_digest", no_hashing)
    plain = result_of(tmp_path / "d", toy_config(steps=2))
    assert "weights_sha256" not in plain and plain["final_step"] == 2


def test_an_unfinished_run_leaves_no_stale_result(tmp_path):
    cfg = toy_config(steps=2)
    train(cfg, str(tmp_path), task=ToyTask(cfg), progress=False, log=lambda m: None)
    assert (tmp_path / "train_result.json").is_file()

    def stop(step, batch):
        raise KeyError("stopped by the test")
    with pytest.raises(KeyError):
        train(toy_config(steps=4), str(tmp_path), task=ToyTask(cfg), progress=False,
              log=lambda m: None, batch_hook=stop)
    assert not (tmp_path / "train_result.json").exists()


# ------------------------------------------------------------------ two real workers
@pytest.mark.slow
def test_two_workers_on_loopback(tmp_path, gap):
    record_path = tmp_path / "record.json"
    proc = subprocess.run(
        [sys.executable, "-m", "tools.experiments.multi_worker", "--work", str(tmp_path / "w"),
         "--steps", "4", "--json", str(record_path), "--collective-timeout-s", "60"],
        cwd=REPO, env={**os.environ, "PYTHONPATH": REPO}, capture_output=True, text=True, timeout=3000)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    r = json.loads(record_path.read_text())
    pair, single = r["runs"]["pair"], r["runs"]["single"]
    assert [w["exit"] for w in pair["workers"]] == [0, 0] and single["workers"][0]["exit"] == 0
    # (a) both workers hold bitwise the same weights and optimizer state at step 4
    assert r["a_worker_final_steps"] == [4, 4]
    assert r["a_worker_digests"][0] is not None and r["a_worker_digests"][0] == r["a_worker_digests"][1]
    # (b) = one process at the same global batch, up to float32 rounding and what it flips (the
    # L_q / L_t masks are fb checks of each path's own flows), compounded over 4 steps: the step-4
    # weights' difference in L2 is a small part of what steps 3-4 alone moved them (some weight
    # by > 1e-3); the losses agree to 1e-3 relative (docs/tests.md)
    flips = "fb-check masks of L_q, L_t may flip (not held), compounded over the steps"
    gap.check("weights at step 4, |pair - single| / |update of steps 3-4| (L2)",
              r["b_weight_diff_over_last_2_steps_update_l2"], 1e-2, flips)
    assert r["b_max_weight_change_last_2_steps"] > 1e-3
    assert len(r["b_losses_single_pair"]) == 4
    gap.check("losses, relative, the worst step", r["b_max_loss_rel_diff"], 1e-3, flips)
    # (c) the run folder holds the chief's files only; the non-chief's temp folder is gone
    files = r["c_run_folder"]
    assert {"config.ini", "metrics.jsonl", "checkpoints/checkpoint"} <= set(files)
    assert sorted(f for f in files if f.endswith(".index")) == ["checkpoints/ckpt-2.index",
                                                               "checkpoints/ckpt-4.index"]
    assert len([f for f in files if f.startswith("logs/")]) == 1  # one event file: the chief's
    assert len(pair["metrics"]) == 4
    assert not r["c_non_chief_checkpoint"].startswith(str(tmp_path / "w" / "pair"))
    assert r["c_non_chief_temp_left"] is False
    # (d) the kill stops the chief with the one-line message, bounded; the restart resumes
    chief = r["d_kill"]["chief_after_kill"]
    assert chief["exit"] == 2 and chief["message"].startswith("flow2stereo train: error: multi-worker training stopped")
    assert "ckpt-2.index" in chief["checkpoints_left"] and "ckpt-4.index" not in chief["checkpoints_left"]
    resumed = r["d_kill"]["resumed"]["workers"]
    assert [w["exit"] for w in resumed] == [0, 0]
    assert [w["resumed_at"] for w in resumed] == [2, 2] and [w["final_step"] for w in resumed] == [4, 4]
    assert resumed[0]["digest"] == resumed[1]["digest"]
    assert r["d_resumed_vs_pair_max_weight_diff"] < 1e-5
    # a worker that hangs (SIGSTOP) stops the chief too: the health check or collective_timeout_s
    hung = r["d_kill"]["chief_after_stop"]
    assert hung["exit"] == 2 and hung["message"].startswith("flow2stereo train: error: multi-worker training stopped")
