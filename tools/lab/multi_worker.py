"""Two-worker stage-1 training on loopback: the processes, their logs and what they wrote.

The pieces of ``tools/experiments/multi_worker.py`` (its docstring says what it proves): start
``python -m flow2stereo_tf.cli train`` as one process or as two workers on 127.0.0.1 with
``TF_CONFIG`` from ``training.distribute.tf_config``, each bounded in time, and read back each
worker's result file (``train --result``: final step, weight digest, last checkpoint, the step
it resumed from), the checkpoints, the metrics and the chief's message after a lost worker.
"""
from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time

import numpy as np

from flow2stereo_tf.storage import checkpoint_dir, checkpoint_prefix, worker_temp_dir
from flow2stereo_tf.training.distribute import tf_config

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

def free_ports(n: int) -> list:
    """n distinct free TCP ports on 127.0.0.1 (held together, so they differ)."""
    socks = [socket.socket() for _ in range(n)]
    for s in socks:
        s.bind(("127.0.0.1", 0))
    ports = [s.getsockname()[1] for s in socks]
    for s in socks:
        s.close()
    return ports


def train_command(world: str, out: str, args, strategy: str, result: str) -> list:
    sets = {"data.root": world, "train.strategy": strategy, "train.batch_size": 2,
            "train.steps": args.steps, "train.checkpoint_every": 2, "train.keep_checkpoints": 10,
            "train.log_every": 1, "train.image_summary_every": 0, "train.precision": "float32",
            "train.jit_compile": "false", "train.epsilon": 1.0, "train.learning_rate": 0.01,
            # L_p on every pixel throughout (no all-occluded steps); = steps, since train refuses
            # a run that ends before its masks switch on
            "train.no_occlusion_steps": args.steps,
            "train.collective_timeout_s": args.collective_timeout_s}
    cmd = [sys.executable, "-m", "flow2stereo_tf.cli", "train", "--config",
           os.path.join(ROOT, "configs", "synthetic_tiny.ini"), "--out", out, "--no-progress",
           "--result", result, "--weights-digest"]
    return cmd + [a for k, v in sets.items() for a in ("--set", f"{k}={v}")]


def start(world: str, out: str, args, workers: int, tag: str) -> list:
    """Popen the ``train`` processes of one run (1 = default strategy); logs in <out>.<tag>.<i>.log,
    results in <out>.<tag>.<i>.result.json."""
    hosts = [f"127.0.0.1:{p}" for p in free_ports(workers)]
    procs = []
    for i in range(workers):
        env = {**os.environ, "PYTHONPATH": ROOT, "TF_CPP_MIN_LOG_LEVEL": "2"}
        env.pop("TF_CONFIG", None)
        if workers > 1:
            env["TF_CONFIG"] = tf_config(hosts, i)
        log, result = open(f"{out}.{tag}.{i}.log", "w"), f"{out}.{tag}.{i}.result.json"
        if os.path.exists(result):
            os.remove(result)
        cmd = train_command(world, out, args, "multi_worker" if workers > 1 else "default", result)
        procs.append(subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT,
                                      start_new_session=True))
        procs[-1].log_path, procs[-1].result_path = log.name, result
    return procs


def wait_all(procs: list, deadline: float) -> list:
    """Exit codes; every process still running at ``deadline`` is killed (code None)."""
    codes = []
    for p in procs:
        try:
            codes.append(p.wait(timeout=max(deadline - time.time(), 0.1)))
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
            codes.append(None)
    return codes


def log_text(proc) -> str:
    with open(proc.log_path) as f:
        return f.read()


def finished(procs: list, codes: list) -> list:
    """Per process: exit code, final digest and step, its last checkpoint, the step it resumed
    from (None: it started afresh) - from its result file, absent when it did not finish - and
    the last lines of its log."""
    out = []
    for p, code in zip(procs, codes):
        result = {}
        if os.path.isfile(p.result_path):
            with open(p.result_path, encoding="utf-8") as f:
                result = json.load(f)
        resumed = result.get("resumed_from") is not None
        out.append({"exit": code, "digest": result.get("weights_sha256"),
                    "final_step": result.get("final_step"),
                    "checkpoint": result.get("last_checkpoint"),
                    "resumed_at": result.get("start_step") if resumed else None,
                    "tail": [ln for ln in log_text(p).splitlines() if "flow2stereo train" in ln][-2:]})
    return out


def run(world, out, args, workers, tag) -> dict:
    load = os.getloadavg()[0]
    t0 = time.time()
    procs = start(world, out, args, workers, tag)
    codes = wait_all(procs, t0 + args.process_timeout_s)
    return {"workers": finished(procs, codes), "wall_s": round(time.time() - t0, 1),
            "load_before": round(load, 2), "metrics": metrics(out)}


def metrics(out: str) -> list:
    path = os.path.join(out, "metrics.jsonl")
    return [json.loads(ln) for ln in open(path)] if os.path.isfile(path) else []


def checkpoint(out: str, step: int) -> dict:
    import tensorflow as tf
    reader = tf.train.load_checkpoint(checkpoint_prefix(checkpoint_dir(out), step))
    return {k: reader.get_tensor(k) for k in reader.get_variable_to_shape_map()
            if k.startswith("optimizer/_trainable_variables/")}  # the model's weights


def weight_difference(a: dict, b: dict) -> float:
    assert a.keys() == b.keys() and a, (len(a), len(b))
    return float(max(np.max(np.abs(a[k] - b[k])) for k in a))


def weight_distance(a: dict, b: dict) -> float:
    """The L2 norm of a - b over all weights (one vector)."""
    assert a.keys() == b.keys() and a, (len(a), len(b))
    return float(np.sqrt(sum(np.sum(np.square(a[k].astype(np.float64) - b[k])) for k in a)))


def folder_listing(out: str) -> list:
    return sorted(os.path.relpath(os.path.join(d, f), out) for d, _, fs in os.walk(out) for f in fs)


def interrupt(world, out, args, sig, tag) -> dict:
    """The pair with worker 1 sent ``sig`` once the chief has saved ckpt-2: how the chief stops."""
    t0 = time.time()
    procs = start(world, out, args, 2, tag)
    marker = checkpoint_prefix(checkpoint_dir(out), 2) + ".index"
    while not os.path.exists(marker) and time.time() < t0 + args.process_timeout_s:
        if any(p.poll() is not None for p in procs):
            break
        time.sleep(0.1)
    os.killpg(procs[1].pid, sig)
    sent = time.time()
    codes = wait_all(procs[:1], sent + args.stop_bound_s)  # None: still running at the bound, killed
    chief = finished(procs[:1], codes)[0]
    chief["stopped_after_s"] = round(time.time() - sent, 1)
    os.killpg(procs[1].pid, signal.SIGKILL)
    procs[1].wait()
    # A killed worker cannot delete its temporary folder (named by its pid); this script does.
    shutil.rmtree(worker_temp_dir("worker", 1, procs[1].pid), ignore_errors=True)
    message = [ln for ln in log_text(procs[0]).splitlines() if "multi-worker training stopped" in ln]
    chief["message"] = message[-1] if message else None
    chief["checkpoints_left"] = sorted(f for f in os.listdir(os.path.dirname(marker)) if f.endswith(".index"))
    return chief


def step_seconds(record: dict) -> float:
    rates = [m["steps_per_sec"] for m in record["metrics"] if m.get("steps_per_sec")]
    return round(1.0 / rates[-1], 3) if rates else float("nan")
