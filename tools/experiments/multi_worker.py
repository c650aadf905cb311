"""Two-worker stage-1 training on loopback: [train] strategy = multi_worker, proven.

    python -m tools.experiments.multi_worker --json docs/runs/multi_worker_loopback.json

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
import os
import shutil
import signal
import sys

from flow2stereo_tf import hardware  # noqa: E402
from flow2stereo_tf.atomic import write_json  # noqa: E402
from flow2stereo_tf.data.synthetic import render_world  # noqa: E402
from flow2stereo_tf.demo.provenance import provenance  # noqa: E402
from tools.lab.multi_worker import (  # noqa: E402
    checkpoint,
    folder_listing,
    interrupt,
    run,
    step_seconds,
    weight_difference,
    weight_distance,
)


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
    record = {"provenance": provenance(argv), "world": "2 scenes 64x128, render_world seed 0",
              "settings": {"steps": n, "global_batch": 2, "lr": 0.01, "adam_epsilon": 1.0,
                           "collective_timeout_s": args.collective_timeout_s},
              "a_worker_digests": [w["digest"] for w in pair["workers"]],
              "a_worker_final_steps": [w["final_step"] for w in pair["workers"]],
              "b_max_weight_diff_pair_vs_single": weight_difference(mine, ref),
              "b_max_weight_change_last_2_steps": update,
              "b_weight_diff_over_last_2_steps_update_l2": weight_distance(mine, ref) / weight_distance(ref, ref_prev),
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
                "b_weight_diff_over_last_2_steps_update_l2",
                "b_max_loss_rel_diff", "c_non_chief_checkpoint", "c_non_chief_temp_left",
                "d_resumed_vs_pair_max_weight_diff"):
        print(f"{key}: {record[key]}")
    chief = kill["chief_after_kill"]
    print(f"d: chief exit {chief['exit']} {chief['stopped_after_s']} s after the kill: {chief['message']}")
    hung = kill["chief_after_stop"]
    print(f"d: chief exit {hung['exit']} {hung['stopped_after_s']} s after SIGSTOP: {hung['message']}")
    print(f"d: resumed at steps {[w['resumed_at'] for w in kill['resumed']['workers']]}")
    if args.json:
        write_json(args.json, record)
    return 0


if __name__ == "__main__":
    sys.exit(main())
