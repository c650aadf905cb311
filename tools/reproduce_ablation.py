"""Reproduce the paper's ablation (Table 3, and Table 2's stereo columns) end to end.

    python -m tools.reproduce_ablation --scale cpu [--out runs/ablation] [--root DIR] [--seed 0]
    python -m tools.reproduce_ablation --scale paper --root /data/kitti --eval-root /data/kitti_eval

Rows: the four stage-1 teachers (L_p; L_p+L_q; L_p+L_t; L_p+L_q+L_t, from configs/stage1_*.ini),
then the four stage-2 students v1..v4 (configs/stage2_v*.ini) initialised from and supervised by
the best teacher (lowest flow EPE-noc: the paper judges stage 1 on confident, mostly
non-occluded pixels), plus the zero-flow and OpenCV baselines.  Every model is evaluated with
``flow2stereo_tf.evaluation.metrics`` (flow: left t -> t+1; stereo: d = max(-u, 0) of left -> right).

Scales:
  tiny   a smoke test of the script (minutes);
  cpu    the synthetic world on 2 CPU cores, about an hour;
  short  a shorter CPU run (~35 min) with the same structure;
  paper  the paper's recipe (configs/ as they are: 320x896 crops, 400k/300k steps) on the
         KITTI multi-view root given by --root; needs GPUs and days.

The script resumes: finished runs, proxies and evaluations are skipped on a re-run.  It ends
with the paper's claims, each reported as HOLDS or DOES NOT HOLD with the numbers, and writes
``OUT/ablation.{json,md}``.
"""
from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")

from flow2stereo_tf.config import Config  # noqa: E402
from flow2stereo_tf.data.datasets import eval_samples  # noqa: E402
from flow2stereo_tf.evaluation.tables import format_table, write_all  # noqa: E402
from flow2stereo_tf.training import recipes  # noqa: E402
from flow2stereo_tf.workflow.baselines import ROW_NAMES, cached_baselines  # noqa: E402
from flow2stereo_tf.workflow.cache import cached  # noqa: E402
from flow2stereo_tf.workflow.logger import logger  # noqa: E402
from flow2stereo_tf.workflow.records import read_json, write_record  # noqa: E402
from flow2stereo_tf.workflow.runs import evaluate, teacher_targets, train_run  # noqa: E402
from flow2stereo_tf.workflow.world import ensure_world  # noqa: E402
from tools.lab.claims import (  # noqa: E402
    format_claims,
    stage1_claims,
    stage2_claims,
    table3_claims,
)

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CONFIGS = os.path.join(REPO, "configs")

TEACHERS = [("L_p", "stage1_lp"), ("L_p+L_q", "stage1_lp_lq"), ("L_p+L_t", "stage1_lp_lt"),
            ("L_p+L_q+L_t", "stage1_lp_lq_lt")]
STUDENTS = [("v1", "stage2_v1"), ("v2", "stage2_v2"), ("v3", "stage2_v3"), ("v4", "stage2_v4")]

# The CPU scales are those of the one recipe (flow2stereo_tf/training/recipes.py); "paper" runs
# configs/ as they are on the KITTI root given by --root.
CPU_SCALES = ("tiny", "short", "cpu")
SCALE_CHOICES = CPU_SCALES + ("paper",)

log = logger("ablation")


def teacher_run_config(cfg_name, scale, root, seed):
    """A stage-1 row: the repo config's loss at the CPU scale's size (or the paper's as is)."""
    base = Config.from_ini(os.path.join(CONFIGS, cfg_name + ".ini"))
    if scale is None:
        return base.override({"data.root": root, "train.seed": seed})
    return recipes.teacher_config(scale, root, seed, base=base)


def student_run_config(cfg_name, scale, root, teacher_dir, proxy_dir, seed):
    """A stage-2 row: the repo config's variant at the CPU scale's size (or the paper's as is)."""
    base = Config.from_ini(os.path.join(CONFIGS, cfg_name + ".ini"))
    if scale is None:
        return base.override({"data.root": root, "train.seed": seed,
                              "self_supervision.teacher_checkpoint": teacher_dir,
                              "self_supervision.proxy_dir": proxy_dir})
    return recipes.student_config(scale, root, teacher_dir, proxy_dir, seed, base=base)


def train_rows(rows, run_config, out, samples, results, times):
    """Train and evaluate each (row name, config name), a done file per row in its run folder."""
    for name, cfg_name in rows:
        run = os.path.join(out, cfg_name)
        cfg = run_config(cfg_name)
        t0 = time.perf_counter()
        log(f"{'teacher' if cfg.train.stage == 1 else 'student'} {name}: {cfg.train.steps} steps")
        train_run(cfg, run, log=log, progress=True)
        times[name] = time.perf_counter() - t0

        def evaluate_row(name=name, run=run, cfg=cfg):
            log(f"evaluating {name}")
            return evaluate(run, samples, cfg.eval, name, dataset="ablation")
        results[name] = cached(os.path.join(run, "ablation_eval.json"), evaluate_row)


def check_records(paths) -> int:
    """Print the claims of ``tools.lab.claims`` on each record (by its schema)."""
    for path in paths:
        record = read_json(path)
        if "branches" in record:
            checked = stage1_claims(record)
        elif "students" in record:
            checked = stage2_claims(record)
        else:
            raise SystemExit(f"{path}: neither a stage1_constraints nor a stage2_variants record")
        print(f"{path}:\n{format_claims(checked)}")
    return 0


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scale", choices=SCALE_CHOICES, default="cpu")
    p.add_argument("--out", default="runs/ablation")
    p.add_argument("--root", default="", help="training root (default: a synthetic world rendered into OUT/world)")
    p.add_argument("--eval-root", default="", help="evaluation root (default: the training root)")
    p.add_argument("--eval-dataset", default="", help="kitti2015 | kitti2012 | synthetic (default by scale)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--check", nargs="+", metavar="RECORD", default=None,
                   help="only check the paper's claims on recorded multi-seed experiments "
                        "(docs/runs/stage1_constraints.json, docs/runs/stage2_variants.json)")
    args = p.parse_args()
    if args.check:
        return check_records(args.check)

    start = time.perf_counter()
    out = os.path.abspath(args.out)
    os.makedirs(out, exist_ok=True)
    scale = recipes.get_scale(args.scale) if args.scale in CPU_SCALES else None
    root = args.root
    if not root:
        if scale is None:
            raise SystemExit("--scale paper needs --root (a KITTI multi-view root)")
        root = ensure_world(os.path.join(out, "world"), scale, args.seed, correspondences="none",
                            workers=2, log=log)
    eval_dataset = args.eval_dataset or ("kitti2015" if scale is None else "synthetic")
    samples = eval_samples(args.eval_root or root, eval_dataset)
    results, times = {}, {}

    train_rows(TEACHERS, lambda c: teacher_run_config(c, scale, root, args.seed), out, samples,
               results, times)
    best_name, best_cfg = min(TEACHERS, key=lambda t: results[t[0]]["flow"]["EPE-noc"])
    best_run = os.path.join(out, best_cfg)
    results["best teacher"] = results[best_name]
    log(f"best teacher (lowest EPE-noc): {best_name}")
    proxy_dir = os.path.join(out, "proxies_" + best_cfg)
    teacher_targets(best_run, root, proxy_dir, ("training",) if scale else ("training", "testing"),
                    log=log, progress=True, dataset="synthetic" if scale else "kitti")
    train_rows(STUDENTS, lambda c: student_run_config(c, scale, root, best_run, proxy_dir, args.seed),
               out, samples, results, times)

    cfg_eval = Config().override({"eval.height": 0, "eval.width": 0}).eval
    results.update(cached_baselines(os.path.join(out, "baselines.json"), samples, cfg_eval,
                                    eval_dataset, 64 if scale else 128))

    order = ["zero_flow", "opencv"] + [n for n, _ in TEACHERS] + [n for n, _ in STUDENTS]
    labels = dict(ROW_NAMES)
    labels.update({n: f"stage 1: {n}" for n, _ in TEACHERS})
    labels.update({n: f"stage 2 {n} (teacher {best_name})" for n, _ in STUDENTS})
    rows = [(labels[k], results[k]) for k in order]
    title = f"Ablation (Table 3 flow / Table 2 stereo columns), scale {args.scale}, data {eval_dataset}"
    write_all(out, "ablation", rows, title=title)
    checked = table3_claims(results)
    seconds = time.perf_counter() - start
    write_record(os.path.join(out, "ablation.json"),
                 {"results": results, "claims": checked, "seconds": seconds, "scale": args.scale,
                  "train_seconds": times, "best_teacher": best_name}, allow_nan=True)
    print(format_table(rows, title=title))
    print("\nThe paper's claims on these numbers:")
    print(format_claims(checked))
    print(f"\ntotal {seconds / 60:.1f} min; outputs in {out}")


if __name__ == "__main__":
    raise SystemExit(main())
