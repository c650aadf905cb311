"""A/B: does a mixed-precision teacher (and its student) from random weights learn as float32 does?

    python -m tools.experiments.bf16_training_ab WORLD OUT [PRECISION ...] [--seeds 0,1,2]
        [--scale short] [--student] [--record docs/runs/bf16_training_ab.json [--earlier OLD.json]]

For each seed and precision (default float32 and mixed_bfloat16): the CPU recipe's teacher at
``--scale`` (``short``: 300 steps of L_p at 64x192, lr 3e-4, no masks; the world is rendered if
WORLD is missing), trained and evaluated on WORLD's evaluation split; with ``--student``, the
teacher's targets (float32 inference) and the recipe's student (``short``: 60 steps of stage 2,
v3) trained at the same precision from that teacher, evaluated likewise.  Evaluation runs in
float32, so the A/B is of training alone; each teacher is evaluated once more with bf16
inference (its change against the float32 evaluation: :func:`inference_summary`).  One call may
do one run (``--seeds 1 float32``): every finished evaluation is kept in OUT/result.json and
skipped on a re-run, so the runs of an A/B can be separate processes.  Prints flow EPE-noc and
stereo D1-all per run and, per stage and precision, the mean and half the range over the seeds,
the change against float32's mean and the verdict (:func:`verdict`).  ``--record`` writes the
A/B of OUT/result.json with the teachers' loss curves and its provenance (no training).  The 16-bit networks keep the float32
flow path (``networks.precision``).  Meant for a CPU with native bf16 (AMX or AVX512_BF16):
emulated bf16 (AVX2 only) runs 8-10x slower.
"""
import argparse
import json
import os
import sys
import time
from datetime import datetime, timezone

import numpy as np

from flow2stereo_tf import hardware
from flow2stereo_tf.atomic import read_json, write_json
from flow2stereo_tf.data.datasets import eval_samples
from flow2stereo_tf.demo.records import write_record
from flow2stereo_tf.demo.runs import evaluate, teacher_targets
from flow2stereo_tf.demo.world import ensure_world
from flow2stereo_tf.networks import load_model
from flow2stereo_tf.storage import METRICS_FILENAME
from flow2stereo_tf.training import recipes
from tools.lab.runs import metrics, train_and_evaluate

KEYS = (("flow", "EPE-noc"), ("stereo", "D1-all"))
STAGES = ("teacher", "student")
# Each teacher evaluated once more with bf16 inference: the change of its own float32 evaluation.
BF16_INFERENCE = "teacher_bf16_inference"
# "Learns as well": the 16-bit mean within this share of float32's (lower is better for both).
TOLERANCE = 0.05


def summary(runs: dict, stage: str) -> dict:
    """Per precision: mean and half the range over seeds of ``stage``'s flow EPE-noc and stereo
    D1-all, and the relative change of the mean against float32's.

    ``runs``: {precision: {seed: {stage: {"flow": {...}, "stereo": {...}}}}}.
    """
    out = {}
    for prec, by_seed in runs.items():
        rows = [r[stage] for r in by_seed.values() if stage in r]
        if not rows:
            continue
        out[prec] = {}
        for part, key in KEYS:
            values = np.array([r[part][key] for r in rows])
            out[prec][f"{part} {key}"] = {"values": [float(v) for v in values],
                                          "mean": float(values.mean()),
                                          "half_range": float(np.ptp(values) / 2),
                                          "seeds": len(values)}
    if "float32" in out:
        for prec, rows in out.items():
            for name, row in rows.items():
                ref = out["float32"][name]
                row["change_vs_float32"] = (row["mean"] - ref["mean"]) / ref["mean"]
                if prec != "float32":
                    row["verdict"] = verdict(row, ref)
    return out


def verdict(row: dict, ref: dict, tolerance: float = TOLERANCE) -> str:
    """"as well": the mean is at most ``tolerance`` above float32's; "worse": more than that,
    and the gap of the means is beyond the spread (the sum of both half ranges); "undecided":
    more than ``tolerance`` above, within the spread.  (Both metrics: lower is better.)"""
    gap = row["mean"] - ref["mean"]
    if gap <= tolerance * ref["mean"]:
        return "as well"
    return "worse" if gap > row["half_range"] + ref["half_range"] else "undecided"


def load_runs(path: str) -> dict:
    """OUT/result.json's runs (seeds as ints), {} if there is none."""
    if not os.path.isfile(path):
        return {}
    return {prec: {int(s): r for s, r in by_seed.items()}
            for prec, by_seed in read_json(path).get("runs", {}).items()}


def loss_curves(out: str, runs: dict) -> dict:
    """{precision: {seed: [[step, loss], ...]}}: each teacher's logged L_p from its run folder's
    metrics file (how fast it left the random-weights loss)."""
    curves = {}
    for prec, by_seed in runs.items():
        for seed in by_seed:
            path = os.path.join(out, f"{prec}_seed{seed}", METRICS_FILENAME)
            if os.path.isfile(path):
                with open(path, encoding="utf-8") as f:
                    rows = [json.loads(line) for line in f if line.strip()]
                curves.setdefault(prec, {})[seed] = [[r["step"], r["loss"]] for r in rows]
    return curves


def stamp(minutes: float) -> dict:
    """Where and how one run was made (the A/B's runs are separate processes)."""
    return {"minutes": minutes, "cpu": hardware.describe(),
            "date": datetime.now(timezone.utc).isoformat(timespec="seconds"),
            "argv": " ".join(["python -m tools.experiments.bf16_training_ab", *sys.argv[1:]])}


def run_one(args, scale, prec: str, seed: int, done: dict) -> bool:
    """Train and evaluate what is missing of one (precision, seed); True if anything ran."""
    samples = eval_samples(args.world, "synthetic")
    teacher_dir = os.path.join(args.out, f"{prec}_seed{seed}")
    cfg = recipes.teacher_config(scale, args.world, seed=seed).override({"train.precision": prec})
    ran = False
    if "teacher" not in done:
        t = time.time()
        m = train_and_evaluate(cfg, teacher_dir, samples, label="model", dataset="")
        done["teacher"] = {**metrics(m), **stamp((time.time() - t) / 60)}
        ran = True
    if BF16_INFERENCE not in done:
        t = time.time()
        m = evaluate(load_model(teacher_dir, precision="mixed_bfloat16"), samples, cfg.eval,
                     "model", dataset="")
        done[BF16_INFERENCE] = {**metrics(m), **stamp((time.time() - t) / 60)}
        ran = True
    if args.student and "student" not in done:
        targets = teacher_dir + "_targets"
        t = time.time()
        teacher_targets(teacher_dir, args.world, targets)
        cfg = recipes.student_config(scale, args.world, teacher_dir, targets, seed=seed).override(
            {"train.precision": prec})
        m = train_and_evaluate(cfg, teacher_dir + "_student", samples, label="model", dataset="")
        done["student"] = {**metrics(m), **stamp((time.time() - t) / 60)}
        ran = True
    return ran


def inference_summary(runs: dict) -> dict:
    """Per training precision: the change of each teacher's flow EPE-noc and stereo D1-all
    when it is evaluated with bf16 inference instead of float32 (values per seed in units of
    the metric, and their mean and largest size)."""
    out = {}
    for prec, by_seed in runs.items():
        rows = [r for r in by_seed.values() if "teacher" in r and BF16_INFERENCE in r]
        if not rows:
            continue
        out[prec] = {}
        for part, key in KEYS:
            d = np.array([r[BF16_INFERENCE][part][key] - r["teacher"][part][key] for r in rows])
            out[prec][f"{part} {key}"] = {"changes": [float(v) for v in d],
                                          "mean_change": float(d.mean()),
                                          "largest_change": float(np.abs(d).max())}
    return out


def print_summary(runs: dict) -> None:
    for stage in STAGES:
        for prec, rows in summary(runs, stage).items():
            print(stage, prec, {k: (round(v["mean"], 3), round(v["half_range"], 3),
                                    round(v.get("change_vs_float32", 0.0), 3), v.get("verdict", ""))
                                for k, v in rows.items()}, flush=True)
    for prec, rows in inference_summary(runs).items():
        print("bf16 inference of the", prec, "teachers",
              {k: (round(v["mean_change"], 3), round(v["largest_change"], 3)) for k, v in rows.items()},
              flush=True)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("world")
    p.add_argument("out")
    p.add_argument("precisions", nargs="*", default=["float32", "mixed_bfloat16"])
    p.add_argument("--seeds", default="0,1,2")
    p.add_argument("--scale", default="short")
    p.add_argument("--student", action="store_true", help="also the student of each teacher")
    p.add_argument("--record", default="", help="write the A/B record here (no training)")
    p.add_argument("--earlier", default="", help="with --record: an earlier record of this A/B, "
                   "kept whole under 'earlier' (its own provenance with it)")
    args = p.parse_args(argv)
    result_path = os.path.join(args.out, "result.json")
    runs = load_runs(result_path)
    if args.record:
        record = {"what": "tools/experiments/bf16_training_ab.py: teachers (and their students) "
                          "from random weights trained in float32 and 16-bit policies, the same "
                          "seeds, steps and world; evaluated in float32",
                  "scale": args.scale, "scale_settings": vars(recipes.get_scale(args.scale)),
                  "tolerance": TOLERANCE, "verdict_rule": " ".join(verdict.__doc__.split()),
                  "runs": runs, "summary": {s: summary(runs, s) for s in STAGES},
                  "bf16_inference": inference_summary(runs),
                  "teacher_loss": loss_curves(args.out, runs)}
        if args.earlier:
            record["earlier"] = read_json(args.earlier)
        write_record(args.record, record, allow_nan=True)
        print_summary(runs)
        return 0
    scale = recipes.get_scale(args.scale)
    ensure_world(args.world, scale, seed=0, correspondences="none")
    os.makedirs(args.out, exist_ok=True)
    for seed in [int(s) for s in args.seeds.split(",") if s]:
        for prec in args.precisions:
            done = runs.setdefault(prec, {}).setdefault(seed, {})
            if run_one(args, scale, prec, seed, done):
                for stage in STAGES:
                    if stage in done:  # the bf16 inference rows are in the summary
                        print(prec, seed, stage, f"{done[stage]['minutes']:.1f} min",
                              done[stage]["flow"]["EPE-noc"], done[stage]["stereo"]["D1-all"],
                              flush=True)
                write_json(result_path, {"scale": args.scale, "runs": runs}, allow_nan=True)
    print_summary(runs)
    return 0


if __name__ == "__main__":
    sys.exit(main())
