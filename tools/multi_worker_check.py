"""Two-worker stage-1 training on loopback: [train] strategy = multi_worker, proven.

    PYTHONPATH=. python tools/multi_worker_check.py --json docs/runs/multi_worker_loopback.json

Renders a tiny synthetic world, then runs ``python -m flow2stereo_tf.cli train`` as
  single  one process, strategy default, global batch 2;
  pair    two workers on 127.0.0.1 (TF_CONFIG from distribute.tf_config), multi_worker,
          global batch 2 (1 per worker), the same --out for both;
  killed  the pair again; worker 1 is SIGKILLed once the chief has saved ckpt-2;
  resumed the same two commands again, in the killed run's folder;
  hung    the pair again; worker 1 is SIGSTOPped (alive, silent) after ckpt-2.
and records (a) each worker's final weights digest, (b) pair vs single weights and losses,
(c) what is in the run folder and the non-chief's temporary folder, (d) how the chief
stopped after the kill and where the restart resumed, (e) the seconds per step.
Adam's epsilon is 1 here (as in tests/test_distribute.py): its step is then about lr * g,
so equal gradients show as equal weights and a rounding-level gradient difference stays
rounding-level (with eps = 1e-8 the step is ~lr * sign(g), which turns the rounding of
near-zero gradients into 2 lr jumps).  Every process is bounded by --process-timeout-s.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, "tools"))

from provenance import provenance  # noqa: E402

from flow2stereo_tf import hardware  # noqa: E402
from flow2stereo_tf.training.distribute import tf_config  # noqa: E402

DIGEST = re.compile(r"final weights sha256 ([0-9a-f]{64}) at step (\d+)")
CHECKPOINT = re.compile(r"checkpoint (\S+); run folder")


def free_ports(n: int) -> list:
    """n distinct free TCP ports on 127.0.0.1 (held together, so they differ)."""
    socks = [socket.socket() for _ in range(n)]
    for s in socks:
        s.bind(("127.0.0.1", 0))
    ports = [s.getsockname()[1] for s in socks]
    for s in socks:
        s.close()
    return ports


def train_command(world: str, out: str, args, strategy: str) -> list:
    sets = {"data.root": world, "train.strategy": strategy, "train.batch_size": 2,
            "train.steps": args.steps, "train.checkpoint_every": 2, "train.keep_checkpoints": 10,
            "train.log_every": 1, "train.image_summary_every": 0, "train.precision": "float32",
            "train.jit_compile": "false", "train.epsilon": 1.0, "train.learning_rate": 0.01,
            "train.no_occlusion_steps": 1000,  # L_p on every pixel: no all-occluded steps
            "train.collective_timeout_s": args.collective_timeout_s}
    cmd = [sys.executable, "-m", "flow2stereo_tf.cli", "train", "--config",
           os.path.join(ROOT, "configs", "synthetic_tiny.ini"), "--out", out, "--no-progress"]
    return cmd + [a for k, v in sets.items() for a in ("--set", f"{k}={v}")]


def start(world: str, out: str, args, workers: int, tag: str) -> list:
    """Popen the ``train`` processes of one run (1 = default strategy); logs in <out>.<tag>.<i>.log."""
    hosts = [f"127.0.0.1:{p}" for p in free_ports(workers)]
    procs = []
    for i in range(workers):
        env = {**os.environ, "PYTHONPATH": ROOT, "TF_CPP_MIN_LOG_LEVEL": "2"}
        env.pop("TF_CONFIG", None)
        if workers > 1:
            env["TF_CONFIG"] = tf_config(hosts, i)
        log = open(f"{out}.{tag}.{i}.log", "w")
        cmd = train_command(world, out, args, "multi_worker" if workers > 1 else "default")
        procs.append(subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT,
                                      start_new_session=True))
        procs[-1].log_path = log.name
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
    """Per process: exit code, final digest, its last checkpoint, the resume line, the last lines."""
    out = []
    for p, code in zip(procs, codes):
        text = log_text(p)
        digest, ckpt = DIGEST.search(text), CHECKPOINT.search(text)
        resumed = re.search(r"resuming from (\S+) at step (\d+)", text)
        out.append({"exit": code, "digest": digest.group(1) if digest else None,
                    "final_step": int(digest.group(2)) if digest else None,
                    "checkpoint": ckpt.group(1) if ckpt else None,
                    "resumed_at": int(resumed.group(2)) if resumed else None,
                    "tail": [ln for ln in text.splitlines() if "flow2stereo train" in ln][-2:]})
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
    reader = tf.train.load_checkpoint(os.path.join(out, "checkpoints", f"ckpt-{step}"))
    return {k: reader.get_tensor(k) for k in reader.get_variable_to_shape_map()
            if k.startswith("optimizer/_trainable_variables/")}  # the model's weights


def weight_difference(a: dict, b: dict) -> float:
    assert a.keys() == b.keys() and a, (len(a), len(b))
    return float(max(np.max(np.abs(a[k] - b[k])) for k in a))


def folder_listing(out: str) -> list:
    return sorted(os.path.relpath(os.path.join(d, f), out) for d, _, fs in os.walk(out) for f in fs)


def interrupt(world, out, args, sig, tag) -> dict:
    """The pair with worker 1 sent ``sig`` once the chief has saved ckpt-2: how the chief stops."""
    t0 = time.time()
    procs = start(world, out, args, 2, tag)
    marker = os.path.join(out, "checkpoints", "ckpt-2.index")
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
    shutil.rmtree(os.path.join(tempfile.gettempdir(), f"flow2stereo_worker_1_{procs[1].pid}"), ignore_errors=True)
    message = [ln for ln in log_text(procs[0]).splitlines() if "multi-worker training stopped" in ln]
    chief["message"] = message[-1] if message else None
    chief["checkpoints_left"] = sorted(f for f in os.listdir(os.path.dirname(marker)) if f.endswith(".index"))
    return chief


def step_seconds(record: dict) -> float:
    rates = [m["steps_per_sec"] for m in record["metrics"] if m.get("steps_per_sec")]
    return round(1.0 / rates[-1], 3) if rates else float("nan")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--work", default="/tmp/multi_worker_check", help="scratch folder (replaced)")
    p.add_argument("--json", help="write the record here")
    p.add_argument("--steps", type=int, default=6, help="stage-1 steps of each run (>= 4)")
    p.add_argument("--collective-timeout-s", type=float, default=60.0)
    p.add_argument("--stop-bound-s", type=float, default=180.0,
                   help="the chief must stop this soon after the kill")
    p.add_argument("--process-timeout-s", type=float, default=900.0)
    args = p.parse_args(argv)
    if args.steps < 4:
        p.error("--steps must be >= 4 (worker 1 is killed after the checkpoint at step 2)")
    shutil.rmtree(args.work, ignore_errors=True)
    os.makedirs(args.work)
    from flow2stereo_tf.data.synthetic import render_world
    world = os.path.join(args.work, "world")
    render_world(world, scenes=2, size=(64, 128), seed=0, correspondences="none")
    runs = {name: os.path.join(args.work, name) for name in ("single", "pair", "killed", "hung")}
    single = run(world, runs["single"], args, 1, "single")
    pair = run(world, runs["pair"], args, 2, "pair")
    kill = {"chief_after_kill": interrupt(world, runs["killed"], args, signal.SIGKILL, "killed"),
            "resumed": run(world, runs["killed"], args, 2, "resumed"),
            "chief_after_stop": interrupt(world, runs["hung"], args, signal.SIGSTOP, "hung")}

    n, prev = args.steps, args.steps - 2
    ref, ref_prev = checkpoint(runs["single"], n), checkpoint(runs["single"], prev)
    mine = checkpoint(runs["pair"], n)
    update = weight_difference(ref, ref_prev)
    losses = [(a["loss"], b["loss"]) for a, b in zip(single["metrics"], pair["metrics"])]
    non_chief_temp = pair["workers"][1]["checkpoint"]
    record = {**provenance(sys.argv), "world": "2 scenes 64x128, render_world seed 0",
              "settings": {"steps": n, "global_batch": 2, "lr": 0.01, "adam_epsilon": 1.0,
                           "collective_timeout_s": args.collective_timeout_s},
              "a_worker_digests": [w["digest"] for w in pair["workers"]],
              "a_worker_final_steps": [w["final_step"] for w in pair["workers"]],
              "b_max_weight_diff_pair_vs_single": weight_difference(mine, ref),
              "b_max_weight_change_last_2_steps": update,
              "b_max_loss_rel_diff": max(abs(a - b) / abs(a) for a, b in losses),
              "b_losses_single_pair": losses,
              "c_run_folder": folder_listing(runs["pair"]),
              "c_non_chief_checkpoint": non_chief_temp,
              "c_non_chief_temp_left": bool(non_chief_temp) and os.path.exists(os.path.dirname(non_chief_temp)),
              "d_kill": kill,
              "d_resumed_vs_pair_max_weight_diff": weight_difference(checkpoint(runs["killed"], n), mine),
              "runs": {"single": single, "pair": pair},
              "e_seconds_per_step": {"1 process x batch 2 (default)": step_seconds(single),
                                     "2 workers x batch 1 (multi_worker)": step_seconds(pair)}}
    print(f"CPU: {hardware.describe()}; {os.cpu_count()} logical cores, shared with other jobs "
          f"(1-min load before the runs: single {single['load_before']}, pair {pair['load_before']})")
    print("| run | s/step (steps 2..%d) | wall s (start to exit) |\n|---|---|---|" % n)
    for (name, sec), r in zip(record["e_seconds_per_step"].items(), (single, pair)):
        print(f"| {name} | {sec} | {r['wall_s']} |")
    for key in ("a_worker_digests", "b_max_weight_diff_pair_vs_single", "b_max_weight_change_last_2_steps",
                "b_max_loss_rel_diff", "c_non_chief_checkpoint", "c_non_chief_temp_left",
                "d_resumed_vs_pair_max_weight_diff"):
        print(f"{key}: {record[key]}")
    chief = kill["chief_after_kill"]
    print(f"d: chief exit {chief['exit']} {chief['stopped_after_s']} s after the kill: {chief['message']}")
    hung = kill["chief_after_stop"]
    print(f"d: chief exit {hung['exit']} {hung['stopped_after_s']} s after SIGSTOP: {hung['message']}")
    print(f"d: resumed at steps {[w['resumed_at'] for w in kill['resumed']['workers']]}")
    if args.json:
        os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
        with open(args.json, "w") as f:
            json.dump(record, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
