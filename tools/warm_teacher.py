"""Train a warm L_p teacher on the synthetic world at the CPU scale, and record its learning curve.

    python -m tools.warm_teacher [--scale warm] [--out runs/warm_teacher] [--eval-every 500]

The recipe is ``flow2stereo_tf.training.recipes`` scale "warm" (or ``kitti_geometry``: see its
table) - for "warm": 16 scenes at 64x192 (medium),
L_p alone, 64x192 crops, batch 1, lr 3e-4 halved at half the run, no occlusion masks for the first
half then masks (TF1's phases), float32 (a bf16 teacher did not learn: docs/reproduction.md).
Every ``--eval-every`` steps the teacher is evaluated on the world's KITTI-style pairs next to
zero flow and OpenCV DIS / SGBM, and ``OUT/warm_teacher.json`` is rewritten: killed and re-run,
the script resumes from the last checkpoint and keeps the curve it has.  The goal (flow EPE-noc
<= 1.6x DIS and D1-all <= 1.6x SGBM) is checked on the last row.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")

from flow2stereo_tf import hardware  # noqa: E402
from flow2stereo_tf.atomic import read_json  # noqa: E402
from flow2stereo_tf.data.datasets import eval_samples  # noqa: E402
from flow2stereo_tf.demo.baselines import cached_baselines  # noqa: E402
from flow2stereo_tf.demo.logger import logger  # noqa: E402
from flow2stereo_tf.demo.records import write_record  # noqa: E402
from flow2stereo_tf.demo.runs import evaluate, train_run  # noqa: E402
from flow2stereo_tf.demo.world import ensure_world  # noqa: E402
from flow2stereo_tf.training import recipes  # noqa: E402
from tools.lab.runs import metrics_of  # noqa: E402

GOAL_RATIO = 1.6

log = logger("warm")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scale", default="warm", choices=("warm", "kitti_geometry"))
    p.add_argument("--out", default="runs/warm_teacher")
    p.add_argument("--steps", type=int, default=None, help="default: the scale's")
    p.add_argument("--eval-every", type=int, default=500)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)

    scale = recipes.get_scale(args.scale)
    args.steps = args.steps or scale.teacher_steps
    out = os.path.abspath(args.out)
    world, run = os.path.join(out, "world"), os.path.join(out, "teacher")
    os.makedirs(out, exist_ok=True)
    ensure_world(world, scale, args.seed, correspondences="first", workers=2, log=log)
    samples = eval_samples(world, "synthetic")
    config = recipes.teacher_config(scale, world, args.seed).override({
        "train.precision": "float32", **recipes.run_length(args.steps),
        "train.no_occlusion_steps": min(scale.no_occlusion_steps, args.steps),
        "train.checkpoint_every": args.eval_every,
        # resolved once for the whole run (each block below is a shorter train() call)
        "train.jit_compile": hardware.resolve("float32", "auto").jit_compile})
    baselines = cached_baselines(os.path.join(out, "baselines.json"), samples, config.eval, log=log)
    goal = {"flow_EPE-noc": GOAL_RATIO * baselines["opencv"]["flow"]["EPE-noc"],
            "stereo_D1-all": GOAL_RATIO * baselines["opencv"]["stereo"]["D1-all"]}
    record_path = os.path.join(out, "warm_teacher.json")
    # The curve is the cache: killed and re-run, the script keeps the rows it has.
    record = read_json(record_path, {"curve": []})
    done = {row["steps"] for row in record["curve"]}
    log(f"goal: flow EPE-noc <= {goal['flow_EPE-noc']:.3f}, D1-all <= {goal['stereo_D1-all']:.2f}% "
        f"({GOAL_RATIO}x OpenCV DIS / SGBM); {hardware.describe()}")
    for target in range(args.eval_every, args.steps + 1, args.eval_every):
        if target in done:
            continue
        start = time.perf_counter()
        result = train_run(config.override({"train.steps": target}), run, log=log)
        seconds = time.perf_counter() - start
        metrics = evaluate(run, samples, config.eval, f"warm teacher step {target}")
        rate = [m["steps_per_sec"] for m in result.metrics if m.get("steps_per_sec")]
        record["curve"].append({
            "steps": target, "train_seconds": round(seconds, 1),
            "steps_per_sec": rate[-1] if rate else None,
            "masks": target > config.train.no_occlusion_steps,
            "flow": metrics["flow"], "stereo": metrics["stereo"]})
        last = record["curve"][-1]
        log(f"step {target}: flow EPE-noc {last['flow']['EPE-noc']:.3f}, "
            f"D1-all {last['stereo']['D1-all']:.2f}% ({seconds / 60:.1f} min)")
        minutes = sum(r["train_seconds"] for r in record["curve"]) / 60
        record.update({
            "cpu": hardware.describe(), "recipe": f"flow2stereo_tf.training.recipes scale {args.scale}",
            "command": "python -m tools.warm_teacher " + " ".join(argv or sys.argv[1:]),
            "world": {"root": world, "scenes": scale.scenes, "size": list(scale.world_size),
                      "difficulty": scale.difficulty, "seed": args.seed},
            "warm_teacher": {"steps": target, "minutes": round(minutes, 1),
                             "checkpoint": run, "flow": last["flow"], "stereo": last["stereo"]},
            "baselines": metrics_of(baselines),
            "goal": goal,
            "goal_reached": bool(last["flow"]["EPE-noc"] <= goal["flow_EPE-noc"]
                                 and last["stereo"]["D1-all"] <= goal["stereo_D1-all"])})
        record = write_record(record_path, record, argv)
    log(f"done: {json.dumps(record.get('warm_teacher', {}).get('steps'))} steps; "
        f"goal reached: {record.get('goal_reached')}")


if __name__ == "__main__":
    main()
