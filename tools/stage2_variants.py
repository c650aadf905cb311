"""Stage 2 in the paper's setting: the students v1-v4 of one or more stage-1 teachers.

    python -m tools.stage2_variants --teacher L_p=runs/constraints/L_p_sum_seed0 \
        --teacher L_p+L_q+L_t=runs/constraints/L_p_L_q_L_t_sum_seed0 --world runs/warm/world \
        [--variants v1,v2,v3,v4] [--seeds 0,1,2] [--steps 1000] [--batch 4] \
        [--out runs/stage2] [--record docs/runs/stage2_variants.json] [--oracle-init RUN_FOLDER] \
        [--set KEY=VALUE --lever NAME] [--scale warm|kitti_geometry] [--control]

For each teacher: its 12 maps and confidence maps on the world's training samples
(``generate-proxies``, once, at the scale's inference size), then each variant
(``configs/stage2_v*.ini`` at the CPU scale ``--scale``: ``warm`` = the teacher's 64x192 crops of
64x192 frames, 48x160 patches, native evaluation; ``kitti_geometry`` = 64x192 crops of 75x266
frames, 45x136 patches, evaluation and targets at 64x256; Adam 1e-4 halved at half the steps)
for each seed (data order and challenging draws), initialised from the teacher, evaluated once
on the world's KITTI-style pairs, with the occluded pixels split into in frame and out of frame
and the out-of-frame ones binned by how far their match lands outside
(``tools.lab.occlusion_breakdown``).  Each target folder's ``patch_bins``: the share of confident
patch pixels whose target lands outside the patch (what the crop task hallucinates), binned the
same way.  ``--control`` adds, per seed, the teacher continued with its own stage-1 loss for the
students' steps, batch and learning rate from the same checkpoint: what the same images and
optimiser steps give without stage 2.  ``--oracle-init RUN`` adds the teacher
"oracle": the world's exact non-occluded maps as targets and their visibility as confidence
(``tools.lab.oracle_targets``), the students initialised from RUN (the warm teacher): the bound of
what stage 2 learns from perfect targets.  ``--set KEY=VALUE --lever NAME`` trains the students
with config overrides (a lever to try), named NAME in the run folders and the rows.  Re-running
skips what is done and resumes an interrupted student; each teacher evaluation, target folder and
student records its teacher (``maker``: checkpoint, step, sha256), and a re-run with another
teacher under the same name is refused, naming both.  The record has the schema
``{"world", "teachers": [{"loss", "checkpoint", "maker", "flow", "stereo", "occlusion_split"}],
"students": [{"variant", "teacher", "seed", "steps", "batch", "lever", "overrides", "init", "maker",
"flow", "stereo", "occlusion_split", "provenance"}], "fills": [...], "summary": [...]}`` (metric
keys of ``flow2stereo eval --json``; ``fills`` from ``tools/stage2_references.py``), plus the
mean and spread of each (teacher, variant, steps, lever).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")

from flow2stereo_tf import hardware  # noqa: E402
from flow2stereo_tf.config import Config  # noqa: E402
from flow2stereo_tf.data.datasets import eval_samples  # noqa: E402
from flow2stereo_tf.data.kitti import find_multiview_samples  # noqa: E402
from flow2stereo_tf.demo.cache import cached  # noqa: E402
from flow2stereo_tf.demo.logger import logger  # noqa: E402
from flow2stereo_tf.demo.provenance import provenance  # noqa: E402
from flow2stereo_tf.demo.records import write_record  # noqa: E402
from flow2stereo_tf.demo.runs import evaluate, teacher_targets, train_run  # noqa: E402
from flow2stereo_tf.errors import Flow2StereoError  # noqa: E402
from flow2stereo_tf.evaluation.loop import model_flow_fn, pair_predictor  # noqa: E402
from flow2stereo_tf.networks.model_io import load_model  # noqa: E402
from flow2stereo_tf.storage.identity import model_identity  # noqa: E402
from flow2stereo_tf.training import recipes  # noqa: E402
from flow2stereo_tf.training.stage2.targets import read_targets, sample_size, targets_path  # noqa: E402
from tools.lab.occlusion_breakdown import breakdown, patch_bins  # noqa: E402
from tools.lab.options import named_path  # noqa: E402
from tools.lab.oracle_targets import write_ground_truth_targets  # noqa: E402
from tools.lab.runs import (
    gather,  # noqa: E402
    metrics,  # noqa: E402
)
from tools.lab.seeds import seed_summary  # noqa: E402

CONFIGS = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "configs")
VARIANTS = ("v1", "v2", "v3", "v4")
REPORTED = {"flow": ("EPE-all", "EPE-noc", "EPE-occ", "Fl-noc"), "stereo": ("EPE-noc", "D1-all")}

log = logger("stage2")


def _length(steps: int, batch: int, overrides=None) -> dict:
    return {**recipes.run_length(steps), "train.batch_size": batch,
            "train.checkpoint_every": max(steps // 4, 1), "train.log_every": max(steps // 10, 1),
            "train.precision": "float32", **(overrides or {})}


def student_config(variant: str, world: str, teacher_dir: str, proxy_dir: str, seed: int,
                   steps: int, batch: int, overrides=None, scale: str = "warm") -> Config:
    """``configs/stage2_<variant>.ini`` at the CPU scale ``scale``, float32."""
    base = Config.from_ini(os.path.join(CONFIGS, f"stage2_{variant}.ini"))
    cfg = recipes.student_config(recipes.get_scale(scale), world, teacher_dir, proxy_dir, seed,
                                 base=base)
    return cfg.override(_length(steps, batch, overrides))


def control_config(world: str, teacher_dir: str, seed: int, steps: int, batch: int,
                   overrides=None, scale: str = "warm") -> Config:
    """The teacher continued with its own stage-1 loss (its run's config.ini) as a student would
    train: from its checkpoint, the students' steps, batch, learning rate and data seed, masks on."""
    sc = recipes.get_scale(scale)
    base = Config.from_ini(os.path.join(teacher_dir, "config.ini"))
    cfg = recipes.teacher_config(sc, world, seed + 1, base=base)
    return cfg.override({"train.init_checkpoint": teacher_dir,
                         "train.learning_rate": sc.student_lr, "train.no_occlusion_steps": 0,
                         "train.geometric_start_step": 0, **_length(steps, batch, overrides)})


def target_pairs(samples, proxy_dir, pair=(1, 3)):
    """(flow, confident) of ``pair`` (left t -> left t+1) of each sample's target file."""
    for sample in samples:
        flows, masks = read_targets(targets_path(proxy_dir, sample.name))
        yield flows[pair], masks[pair][..., 0] > 0.5


def summarise(students):
    """Mean and spread (max - min over seeds) of the reported metrics per (teacher, variant, steps)."""
    return seed_summary(students, ("teacher", "variant", "steps", "lever"), REPORTED,
                        defaults={"lever": ""})


def evaluated(run, samples, scenes, eval_cfg, name):
    """The metrics of a run folder and its occluded split (``tools.lab.occlusion_breakdown``)."""
    model = load_model(run)
    split = breakdown(pair_predictor(model_flow_fn(model, eval_cfg)), scenes)
    return {**metrics(evaluate(model, samples, eval_cfg, name)), "occlusion_split": split}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--teacher", type=named_path, action="append", default=[],
                   help="NAME=RUN_FOLDER of a stage-1 teacher (repeatable), e.g. L_p=runs/x")
    p.add_argument("--world", required=True, help="the synthetic world the teachers trained on")
    p.add_argument("--out", default="runs/stage2")
    p.add_argument("--variants", default=",".join(VARIANTS),
                   help="comma-separated; empty: no students (e.g. only --control)")
    p.add_argument("--seeds", default="0,1,2")
    p.add_argument("--steps", type=int, default=1000)
    p.add_argument("--batch", type=int, default=4, help="student batch (paper: 4)")
    p.add_argument("--record", default="", help="also write the record here (e.g. docs/runs/...)")
    p.add_argument("--oracle-init", default="",
                   help="RUN_FOLDER: also train the oracle students (ground-truth targets), "
                        "initialised from this run")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="a config override of the students (a lever to try; repeatable)")
    p.add_argument("--lever", default="",
                   help="name of the --set overrides, part of the run names and the record's rows")
    p.add_argument("--scale", default="warm", choices=("warm", "kitti_geometry"),
                   help="the CPU scale's crop, patch and inference size (training/recipes.py)")
    p.add_argument("--control", action="store_true",
                   help="also continue each teacher with its stage-1 loss (the control)")
    p.add_argument("--patch-draws", type=int, default=20,
                   help="random patches per training sample for each target folder's patch_bins")
    args = p.parse_args(argv)
    variants = [v for v in args.variants.split(",") if v]
    if not args.teacher and not args.oracle_init:
        p.error("give --teacher NAME=RUN_FOLDER or --oracle-init RUN_FOLDER")
    unknown = sorted(set(variants) - set(VARIANTS))
    if unknown:
        p.error(f"--variants: unknown {unknown}; of {','.join(VARIANTS)}")
    overrides = dict(o.split("=", 1) for o in args.overrides)
    if overrides and not args.lever:
        p.error("--set needs --lever NAME (the run names and the record tell levers apart)")

    world = os.path.abspath(args.world)
    out = os.path.abspath(args.out)
    os.makedirs(out, exist_ok=True)
    samples = eval_samples(world, "synthetic")
    scenes = [s.load() for s in samples]
    train_samples = find_multiview_samples(world, ("training",))
    scale = recipes.get_scale(args.scale)
    eval_cfg = Config().override({"eval.height": scale.eval_size[0],
                                  "eval.width": scale.eval_size[1]}).eval
    target_size = tuple(scale.eval_size) if all(scale.eval_size) else None
    students = []  # this call's, for the closing log

    def write_records():
        # Every teacher and student under --out, this call's and earlier calls'.
        students_all = gather(os.path.join(out, "*", "student_eval.json"))
        write_record([os.path.join(out, "stage2_variants.json"), args.record],
                     {"world": world, "scale": {"name": args.scale, **dataclasses.asdict(scale)},
                      "teachers": gather(os.path.join(out, "teacher_*.json")),
                      "patch_bins": gather(os.path.join(out, "patch_bins_*.json")),
                      "students": students_all,
                      "fills": [r for rows in gather(os.path.join(out, "fills_*.json")) for r in rows],
                      "summary": summarise(students_all)}, argv)

    lever_tag = f"_{args.lever}" if args.lever else ""

    def trained(cfg, run, row):
        """Train ``run`` with ``cfg``, evaluate it: the record's row (``row`` + what was run)."""
        t0 = time.perf_counter()
        result = train_run(cfg, run, log=log)
        minutes = (time.perf_counter() - t0) / 60
        rates = [m["steps_per_sec"] for m in result.metrics if m.get("steps_per_sec")]
        return {**row, "steps": args.steps, "batch": args.batch, "scale": args.scale,
                "minutes_this_call": round(minutes, 1),
                "steps_per_sec": rates[-1] if rates else None, "cpu": hardware.describe(),
                "learning_rate": cfg.train.learning_rate, "lever": args.lever,
                "overrides": overrides, "init": cfg.train.init_checkpoint,
                "provenance": provenance(argv),
                **evaluated(run, samples, scenes, eval_cfg, os.path.basename(run))}

    teachers = list(args.teacher)
    if args.oracle_init:
        teachers.append(("oracle", os.path.abspath(args.oracle_init)))
    for name, teacher_dir in teachers:
        tag, maker = name.replace("+", "_"), None
        proxy_dir = os.path.join(out, f"proxies_{tag}")
        if name == "oracle":  # the world's exact maps; the students start from --oracle-init
            write_ground_truth_targets(world, train_samples, proxy_dir, log=log)
        else:  # each cached piece records the teacher it came from, and refuses another one
            maker = model_identity(teacher_dir)
            cached(os.path.join(out, f"teacher_{tag}.json"), lambda: {
                "loss": name, "checkpoint": teacher_dir,
                **evaluated(teacher_dir, samples, scenes, eval_cfg, name)}, allow_nan=False, maker=maker)
            teacher_targets(teacher_dir, world, proxy_dir, log=log, size=target_size)

        def hallucinated(proxy_dir=proxy_dir, name=name):
            frame = sample_size(train_samples[0])
            return {"targets": name, "frame": list(frame), "crop": list(scale.crop),
                    "patch": list(scale.patch), "draws_per_sample": args.patch_draws,
                    **patch_bins(target_pairs(train_samples, proxy_dir), frame, scale.crop,
                                 scale.patch, args.patch_draws)}
        cached(os.path.join(out, f"patch_bins_{tag}.json"), hallucinated, allow_nan=False,
               maker=maker)
        for seed in (int(s) for s in args.seeds.split(",")):
            if args.control and name != "oracle":
                run = os.path.join(out, f"{tag}_control{lever_tag}_seed{seed}_{args.steps}steps")

                def control(seed=seed, run=run):
                    cfg = control_config(world, teacher_dir, seed, args.steps, args.batch,
                                         overrides, args.scale)
                    log(f"{os.path.basename(run)}: stage 1 continued, {args.steps} steps, "
                        f"batch {args.batch}")
                    return trained(cfg, run, {"variant": "control", "teacher": name, "seed": seed})
                students.append(cached(os.path.join(run, "student_eval.json"), control,
                                       allow_nan=False, maker=maker))
                write_records()
            for variant in variants:
                run = os.path.join(out, f"{tag}_{variant}{lever_tag}_seed{seed}_{args.steps}steps")

                def student(variant=variant, seed=seed, run=run):
                    cfg = student_config(variant, world, teacher_dir, proxy_dir, seed, args.steps,
                                         args.batch, overrides, args.scale)
                    log(f"{os.path.basename(run)}: {args.steps} steps, batch {args.batch}")
                    return trained(cfg, run, {"variant": variant, "teacher": name, "seed": seed})
                students.append(cached(os.path.join(run, "student_eval.json"), student,
                                       allow_nan=False, maker=maker))
                write_records()
    write_records()
    for row in summarise(students):
        log(json.dumps(row))


if __name__ == "__main__":
    try:
        main()
    except Flow2StereoError as e:  # e.g. a cached piece made by another teacher: one line
        sys.exit(f"stage2_variants: error: {e}")
