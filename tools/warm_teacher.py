"""Train a warm L_p teacher on the synthetic world at the CPU scale, and record its learning curve.

    python tools/warm_teacher.py [--out runs/warm_teacher] [--steps 3000] [--eval-every 500]

The recipe is ``flow2stereo_tf.training.recipes`` scale "warm": 16 scenes at 64x192 (medium),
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
from flow2stereo_tf.training import recipes  # noqa: E402

GOAL_RATIO = 1.6


def log(msg):
    print(f"[warm] {msg}", file=sys.stderr, flush=True)


def _load(path, default):
    if os.path.isfile(path):
        with open(path, encoding="utf-8") as f:
            return json.load(f)
    return default


def _dump(path, value):
    tmp = path + ".tmp"
    with open(tmp, "w", encoding="utf-8") as f:
        json.dump(value, f, indent=1, allow_nan=False)
    os.replace(tmp, path)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="runs/warm_teacher")
    p.add_argument("--steps", type=int, default=recipes.SCALES["warm"].teacher_steps)
    p.add_argument("--eval-every", type=int, default=500)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)

    from flow2stereo_tf.data.datasets import eval_samples
    from flow2stereo_tf.data.synthetic import render_world
    from flow2stereo_tf.evaluation.baselines import baseline_results
    from flow2stereo_tf.evaluation.loop import evaluate_model
    from flow2stereo_tf.networks.model_io import load_model
    from flow2stereo_tf.training.loop import train

    scale = recipes.get_scale("warm")
    out = os.path.abspath(args.out)
    world, run = os.path.join(out, "world"), os.path.join(out, "teacher")
    os.makedirs(out, exist_ok=True)
    if not os.path.isfile(os.path.join(world, "world.json")):
        log(f"rendering {scale.scenes} scenes {scale.world_size[0]}x{scale.world_size[1]} -> {world}")
        render_world(world, scenes=scale.scenes, size=scale.world_size, seed=args.seed,
                     difficulty=scale.difficulty, correspondences="first", workers=2, progress=True)
    samples = eval_samples(world, "synthetic")
    config = recipes.teacher_config(scale, world, args.seed).override({
        "train.precision": "float32", "train.steps": args.steps,
        "train.decay_steps": max(args.steps // 2, 1),
        "train.no_occlusion_steps": min(scale.no_occlusion_steps, args.steps),
        "train.checkpoint_every": args.eval_every,
        # resolved once for the whole run (each block below is a shorter train() call)
        "train.jit_compile": hardware.resolve_jit("auto", "float32", steps=args.steps)})
    base_path = os.path.join(out, "baselines.json")
    baselines = _load(base_path, None)
    if baselines is None:
        log("evaluating the zero-flow and OpenCV baselines")
        baselines = baseline_results(samples, config.eval, dataset="synthetic", progress=False,
                                     num_disparities=64)
        _dump(base_path, baselines)
    goal = {"flow_EPE-noc": GOAL_RATIO * baselines["opencv"]["flow"]["EPE-noc"],
            "stereo_D1-all": GOAL_RATIO * baselines["opencv"]["stereo"]["D1-all"]}
    record_path = os.path.join(out, "warm_teacher.json")
    record = _load(record_path, {"curve": []})
    done = {row["steps"] for row in record["curve"]}
    log(f"goal: flow EPE-noc <= {goal['flow_EPE-noc']:.3f}, D1-all <= {goal['stereo_D1-all']:.2f}% "
        f"({GOAL_RATIO}x OpenCV DIS / SGBM); {hardware.describe()}")
    for target in range(args.eval_every, args.steps + 1, args.eval_every):
        if target in done:
            continue
        start = time.perf_counter()
        result = train(config.override({"train.steps": target}), run, progress=False, log=log)
        seconds = time.perf_counter() - start
        metrics = evaluate_model(load_model(run), samples, config.eval, dataset="synthetic",
                                 predictor=f"warm teacher step {target}", progress=False)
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
            "cpu": hardware.describe(), "recipe": "flow2stereo_tf.training.recipes scale warm",
            "command": "python tools/warm_teacher.py " + " ".join(argv or sys.argv[1:]),
            "world": {"root": world, "scenes": scale.scenes, "size": list(scale.world_size),
                      "difficulty": scale.difficulty, "seed": args.seed},
            "warm_teacher": {"steps": target, "minutes": round(minutes, 1),
                             "checkpoint": run, "flow": last["flow"], "stereo": last["stereo"]},
            "baselines": {k: {"flow": baselines[k]["flow"], "stereo": baselines[k]["stereo"]}
                          for k in ("zero_flow", "opencv")},
            "goal": goal,
            "goal_reached": bool(last["flow"]["EPE-noc"] <= goal["flow_EPE-noc"]
                                 and last["stereo"]["D1-all"] <= goal["stereo_D1-all"])})
        _dump(record_path, record)
    log(f"done: {json.dumps(record.get('warm_teacher', {}).get('steps'))} steps; "
        f"goal reached: {record.get('goal_reached')}")


if __name__ == "__main__":
    main()
