"""Stage 2 in the paper's setting: the students v1-v4 of one or more stage-1 teachers.

    python tools/stage2_variants.py --teacher L_p=runs/constraints/L_p_sum_seed0 \
        --teacher L_p+L_q+L_t=runs/constraints/L_p_L_q_L_t_sum_seed0 --world runs/warm/world \
        [--variants v1,v2,v3,v4] [--seeds 0,1,2] [--steps 1000] [--batch 4] \
        [--out runs/stage2] [--record docs/runs/stage2_variants.json]

For each teacher: its 12 maps and confidence maps on the world's training samples
(``generate-proxies``, once), then each variant (``configs/stage2_v*.ini`` at the CPU scale
``warm``: the teacher's 64x192 crops, 48x160 challenging patches, Adam 1e-4 halved at half
the steps) for each seed (data order and challenging draws), initialised from the teacher,
evaluated once on the world's KITTI-style pairs.  Re-running skips what is done and resumes
an interrupted student.  The record has the schema
``{"world", "teachers": [{"loss", "checkpoint", "flow", "stereo"}], "students": [{"variant",
"teacher", "seed", "steps", "batch", "flow", "stereo"}], "summary": [...]}`` (metric keys of
``flow2stereo eval --json``), plus the mean and spread of each (teacher, variant).
"""
from __future__ import annotations

import argparse
import json
import os
import time

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")

from flow2stereo_tf.config import Config  # noqa: E402
from flow2stereo_tf.data.kitti import eval_samples  # noqa: E402
from flow2stereo_tf.experiments.cache import cached, gather  # noqa: E402
from flow2stereo_tf.experiments.logger import logger  # noqa: E402
from flow2stereo_tf.experiments.records import write_record  # noqa: E402
from flow2stereo_tf.experiments.runs import evaluate, metrics, teacher_targets, train_run  # noqa: E402
from flow2stereo_tf.experiments.seeds import seed_summary  # noqa: E402
from flow2stereo_tf.training import recipes  # noqa: E402

CONFIGS = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "configs")
VARIANTS = ("v1", "v2", "v3", "v4")
REPORTED = {"flow": ("EPE-all", "EPE-noc", "EPE-occ", "Fl-noc"), "stereo": ("EPE-noc", "D1-all")}

log = logger("stage2")


def student_config(variant: str, world: str, teacher_dir: str, proxy_dir: str, seed: int,
                   steps: int, batch: int) -> Config:
    """``configs/stage2_<variant>.ini`` at the ``warm`` CPU scale, float32."""
    base = Config.from_ini(os.path.join(CONFIGS, f"stage2_{variant}.ini"))
    cfg = recipes.student_config(recipes.get_scale("warm"), world, teacher_dir, proxy_dir, seed,
                                 base=base)
    return cfg.override({**recipes.run_length(steps), "train.batch_size": batch,
                         "train.checkpoint_every": max(steps // 4, 1),
                         "train.log_every": max(steps // 10, 1),
                         "train.precision": "float32"})


def summarise(students):
    """Mean and spread (max - min over seeds) of the reported metrics per (teacher, variant, steps)."""
    return seed_summary(students, ("teacher", "variant", "steps"), REPORTED)


def teacher_pair(text: str):
    name, sep, path = text.partition("=")
    if not sep or not name or not path:
        raise argparse.ArgumentTypeError(f"--teacher must be NAME=RUN_FOLDER, got {text!r}")
    return name, os.path.abspath(path)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--teacher", type=teacher_pair, action="append", required=True,
                   help="NAME=RUN_FOLDER of a stage-1 teacher (repeatable), e.g. L_p=runs/x")
    p.add_argument("--world", required=True, help="the synthetic world the teachers trained on")
    p.add_argument("--out", default="runs/stage2")
    p.add_argument("--variants", default=",".join(VARIANTS))
    p.add_argument("--seeds", default="0,1,2")
    p.add_argument("--steps", type=int, default=1000)
    p.add_argument("--batch", type=int, default=4, help="student batch (paper: 4)")
    p.add_argument("--record", default="", help="also write the record here (e.g. docs/runs/...)")
    args = p.parse_args(argv)
    variants = args.variants.split(",")
    unknown = sorted(set(variants) - set(VARIANTS))
    if unknown:
        p.error(f"--variants: unknown {unknown}; of {','.join(VARIANTS)}")

    world = os.path.abspath(args.world)
    out = os.path.abspath(args.out)
    os.makedirs(out, exist_ok=True)
    samples = eval_samples(world, "synthetic")
    eval_cfg = Config().override({"eval.height": 0, "eval.width": 0}).eval
    students = []  # this call's, for the closing log

    def write_records():
        # Every teacher and student under --out, this call's and earlier calls'.
        students_all = gather(os.path.join(out, "*", "student_eval.json"))
        write_record([os.path.join(out, "stage2_variants.json"), args.record],
                     {"world": world, "teachers": gather(os.path.join(out, "teacher_*.json")),
                      "students": students_all, "summary": summarise(students_all)}, argv)

    for name, teacher_dir in args.teacher:
        tag = name.replace("+", "_")
        cached(os.path.join(out, f"teacher_{tag}.json"), lambda: {
            "loss": name, "checkpoint": teacher_dir,
            **metrics(evaluate(teacher_dir, samples, eval_cfg, name))}, allow_nan=False)
        proxy_dir = os.path.join(out, f"proxies_{tag}")
        teacher_targets(teacher_dir, world, proxy_dir, log=log)
        for seed in (int(s) for s in args.seeds.split(",")):
            for variant in variants:
                run = os.path.join(out, f"{tag}_{variant}_seed{seed}_{args.steps}steps")

                def student(variant=variant, seed=seed, run=run):
                    cfg = student_config(variant, world, teacher_dir, proxy_dir, seed, args.steps,
                                         args.batch)
                    log(f"{os.path.basename(run)}: {args.steps} steps, batch {args.batch}")
                    t0 = time.perf_counter()
                    train_run(cfg, run, log=log)
                    minutes = (time.perf_counter() - t0) / 60
                    return {"variant": variant, "teacher": name, "seed": seed, "steps": args.steps,
                            "batch": args.batch, "minutes_this_call": round(minutes, 1),
                            **metrics(evaluate(run, samples, eval_cfg, os.path.basename(run)))}
                students.append(cached(os.path.join(run, "student_eval.json"), student,
                                       allow_nan=False))
                write_records()
    write_records()
    for row in summarise(students):
        log(json.dumps(row))


if __name__ == "__main__":
    main()
