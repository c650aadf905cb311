"""Reproduce the paper's ablation (Table 3, and Table 2's stereo columns) end to end.

    python -m tools.reproduce_ablation --scale cpu [--out runs/ablation] [--root DIR] [--seed 0]
    python -m tools.reproduce_ablation --scale paper --root /data/kitti2012,/data/kitti2015 \
        --eval-root /data/kitti2015 [--set train.strategy=mirrored]

The rows are Table 3's nine, as PLAN lists them: the four stage-1 teachers (configs/stage1_*.ini),
then the five stage-2 students (configs/stage2_v*.ini), each initialised from and supervised by
the teacher its row names: rows 5-7 (v1, v2, v3) by row 1 (L_p), row 8 (v3, the final model) and
row 9 (v4) by row 4 (L_p+L_q+L_t); plus the zero-flow and OpenCV baselines.  Every model is
evaluated with ``flow2stereo_tf.evaluation.metrics`` (flow: left t -> t+1; stereo: d = max(-u, 0)
of left -> right).  Every scale follows the plan; it is printed first and kept in the record.

Scales:
  tiny   a smoke test of the script (minutes);
  cpu    the synthetic world on 2 CPU cores, about an hour;
  short  a shorter CPU run (~35 min) with the same structure;
  paper  the paper's recipe (configs/ as they are: 320x896 crops, 400k/300k steps) on the
         KITTI multi-view roots given by --root, scored on the benchmark tree given by
         --eval-root (kitti2015 unless --eval-dataset says otherwise); needs GPUs and days.

``--set KEY=VALUE`` (repeatable) applies to every row's config, e.g. ``train.strategy=mirrored``.

The script resumes: finished runs, targets and evaluations are skipped on a re-run.  It ends
with the paper's claims, each reported as HOLDS or DOES NOT HOLD with the numbers, and writes
``OUT/ablation.{json,md}``.
"""
from __future__ import annotations

import argparse
import os
import sys
import time

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")

from flow2stereo_tf.atomic import read_json  # noqa: E402
from flow2stereo_tf.config import Config, parse_overrides  # noqa: E402
from flow2stereo_tf.data.datasets import eval_samples  # noqa: E402
from flow2stereo_tf.demo.baselines import ROW_NAMES, cached_baselines  # noqa: E402
from flow2stereo_tf.demo.cache import cached  # noqa: E402
from flow2stereo_tf.demo.logger import logger  # noqa: E402
from flow2stereo_tf.demo.records import write_record  # noqa: E402
from flow2stereo_tf.demo.runs import evaluate, teacher_targets, train_run  # noqa: E402
from flow2stereo_tf.demo.world import ensure_world  # noqa: E402
from flow2stereo_tf.errors import ConfigError, Flow2StereoError, TrainingInterrupted  # noqa: E402
from flow2stereo_tf.evaluation.tables import format_table, write_all  # noqa: E402
from flow2stereo_tf.training import recipes  # noqa: E402
from tools.lab.claims import (  # noqa: E402
    format_claims,
    stage1_claims,
    stage2_claims,
    table3_claims,
)

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CONFIGS = os.path.join(REPO, "configs")

# Table 3 row by row: (row, name, stage, config, teacher row).  A student's teacher is the stage-1
# row with the student row's L_q / L_t checkmarks (rows 5-7 have L_p alone, rows 8-9 all three).
PLAN = ((1, "L_p", 1, "stage1_lp", None), (2, "L_p+L_q", 1, "stage1_lp_lq", None),
        (3, "L_p+L_t", 1, "stage1_lp_lt", None), (4, "L_p+L_q+L_t", 1, "stage1_lp_lq_lt", None),
        (5, "v1 from L_p", 2, "stage2_v1", 1), (6, "v2 from L_p", 2, "stage2_v2", 1),
        (7, "v3 from L_p", 2, "stage2_v3", 1), (8, "v3 from L_p+L_q+L_t", 2, "stage2_v3", 4),
        (9, "v4 from L_p+L_q+L_t", 2, "stage2_v4", 4))
ROW = {p[0]: p for p in PLAN}

# The CPU scales are those of the one recipe (flow2stereo_tf/training/recipes.py); "paper" runs
# configs/ as they are on the KITTI root given by --root.
CPU_SCALES = ("tiny", "short", "cpu")
SCALE_CHOICES = CPU_SCALES + ("paper",)

log = logger("ablation")


def run_dir(out, row):
    """A teacher's run folder is its config's name; a student's names its teacher's too."""
    _, _, _, cfg_name, teacher = ROW[row]
    return os.path.join(out, cfg_name if teacher is None else f"{cfg_name}_from_{ROW[teacher][3]}")


def targets_dir(out, teacher_row):
    return os.path.join(out, "targets_" + ROW[teacher_row][3])


def row_config(row, scale, root, out, seed):
    """Row ``row``'s repo config at the CPU scale's size (scale None: the paper's as is); a
    student is initialised from and supervised by the run of its teacher row."""
    _, _, stage, cfg_name, teacher = ROW[row]
    base = Config.from_ini(os.path.join(CONFIGS, cfg_name + ".ini"))
    if stage == 1:
        return (recipes.teacher_config(scale, root, seed, base=base) if scale else
                base.override({"data.root": root, "train.seed": seed}))
    t_dir, p_dir = run_dir(out, teacher), targets_dir(out, teacher)
    if scale:
        return recipes.student_config(scale, root, t_dir, p_dir, seed, base=base)
    return base.override({"data.root": root, "train.seed": seed, "self_supervision.targets_dir": p_dir,
                          "self_supervision.teacher_checkpoint": t_dir})


def row_label(row):
    """"row 5: stage 2 v1 from L_p (teacher row 1)", "row 1: stage 1 L_p"."""
    r, name, stage, _, teacher = ROW[row]
    return f"row {r}: stage {stage} {name}" + (f" (teacher row {teacher})" if teacher else "")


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


def check_paper_roots(args):
    """One line for the paper scale's missing roots, before anything is written."""
    if args.scale != "paper":
        return
    example = "--root /data/kitti2012,/data/kitti2015 --eval-root /data/kitti2015"
    if not args.root:
        raise ConfigError("--scale paper trains on KITTI: give its multi-view roots and the "
                          f"benchmark tree to score, e.g. {example}")
    if not args.eval_root:
        raise ConfigError("--scale paper needs --eval-root, the benchmark tree that is scored "
                          f"({args.eval_dataset or 'kitti2015'}), e.g. {example}")


def eval_cache(folder, dataset):
    """A done file per evaluated dataset: a rerun on kitti2012 never returns kitti2015's numbers."""
    return os.path.join(folder, f"ablation_eval_{dataset}.json")


def main():
    try:
        return reproduce(sys.argv[1:])
    except TrainingInterrupted as e:  # the steps done are saved: a rerun resumes
        print(f"reproduce_ablation: {e}", file=sys.stderr)
        return 128 + int(e.signal_number)
    except KeyboardInterrupt:
        print("reproduce_ablation: interrupted (a rerun resumes)", file=sys.stderr)
        return 130
    except Flow2StereoError as e:
        print(f"reproduce_ablation: error: {e}", file=sys.stderr)
        return 2


def reproduce(argv):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scale", choices=SCALE_CHOICES, default="cpu")
    p.add_argument("--out", default="runs/ablation")
    p.add_argument("--root", default="", help="training root (default: a synthetic world rendered into OUT/world)")
    p.add_argument("--eval-root", default="", help="evaluation root (default: the training root)")
    p.add_argument("--eval-dataset", default="", help="kitti2015 | kitti2012 | synthetic (default by scale)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="a config override for every row, e.g. train.strategy=mirrored (repeatable)")
    p.add_argument("--check", nargs="+", metavar="RECORD", default=None,
                   help="only check the paper's claims on recorded multi-seed experiments "
                        "(docs/runs/stage1_constraints.json, docs/runs/stage2_variants.json)")
    args = p.parse_args(argv)
    if args.check:
        return check_records(args.check)
    check_paper_roots(args)
    overrides = parse_overrides(args.overrides)
    Config().override(overrides, source="--set")  # a bad key stops here, before any work

    start = time.perf_counter()
    out = os.path.abspath(args.out)
    os.makedirs(out, exist_ok=True)
    scale = recipes.get_scale(args.scale) if args.scale in CPU_SCALES else None
    root = args.root
    if not root:
        root = ensure_world(os.path.join(out, "world"), scale, args.seed, correspondences="none",
                            workers=2, log=log)
    eval_dataset = args.eval_dataset or ("kitti2015" if scale is None else "synthetic")
    samples = eval_samples(args.eval_root or root, eval_dataset)
    results, times = {}, {}
    log("plan (Table 3): " + "; ".join(f"{row_label(r)}, {ROW[r][3]}" for r in ROW))
    for r, name, stage, _, teacher in PLAN:
        run, cfg = run_dir(out, r), row_config(r, scale, root, out, args.seed)
        cfg = cfg.override(overrides, source="--set")
        log(f"{row_label(r)}: {cfg.train.steps} steps -> {run}")
        t0 = time.perf_counter()
        train_run(cfg, run, log=log, progress=True)
        times[name] = time.perf_counter() - t0
        results[name] = cached(eval_cache(run, eval_dataset),
                               lambda name=name, run=run, cfg=cfg: evaluate(
                                   run, samples, cfg.eval, name, dataset="ablation"))
        if r in {p[4] for p in PLAN}:  # a teacher of students: its targets (resumable)
            teacher_targets(run, root, targets_dir(out, r), ("training",) if scale else
                            ("training", "testing"), log=log, progress=True,
                            dataset="synthetic" if scale else "kitti")

    cfg_eval = Config().override({"eval.height": 0, "eval.width": 0}).eval
    results.update(cached_baselines(os.path.join(out, f"baselines_{eval_dataset}.json"), samples, cfg_eval,
                                    eval_dataset, 64 if scale else 128))
    labels = {**dict(ROW_NAMES), **{ROW[r][1]: row_label(r) for r in ROW}}
    rows = [(labels[k], results[k]) for k in ["zero_flow", "opencv"] + [p[1] for p in PLAN]]
    title = f"Ablation (Table 3 flow / Table 2 stereo columns), scale {args.scale}, data {eval_dataset}"
    write_all(out, "ablation", rows, title=title)
    checked = table3_claims(results)
    seconds = time.perf_counter() - start
    write_record(os.path.join(out, "ablation.json"),
                 {"results": results, "claims": checked, "seconds": seconds, "scale": args.scale,
                  "train_seconds": times, "plan": [{"row": r, "name": n, "stage": s, "config": c,
                  "teacher_row": t, "teacher": t and ROW[t][1]} for r, n, s, c, t in PLAN]}, allow_nan=True)
    print(format_table(rows, title=title))
    print("\nThe paper's claims on these numbers:")
    print(format_claims(checked))
    print(f"\ntotal {seconds / 60:.1f} min; outputs in {out}")


if __name__ == "__main__":
    raise SystemExit(main())
