#!/usr/bin/env python
"""A short stage 2 on a small synthetic world (CPU): teacher vs student against exact ground truth.

Steps (each skipped when its output already exists, so a second run resumes):

1. the world: ``make-synthetic`` (``--scenes`` scenes of ``--size``);
2. the teacher: ``--teacher`` if given, else a brief stage-1 run (configs/synthetic_tiny.ini,
   ``--teacher-steps`` steps) in OUT/teacher;
3. the proxies: ``generate_proxies`` on the full training images -> OUT/proxies;
4. the student: ``--variant`` config (default v3) scaled down to the world, initialised
   from the teacher, ``--student-steps`` steps -> OUT/student;
5. the table: EPE-all/noc/occ of the left t -> t+1 flow (1->3) and of the disparity
   d = max(-u, 0) of left -> right (1->2) on the world's KITTI-layout evaluation frames
   (frame 10 of every scene, exact ground truth), teacher vs student.

Usage::

    python tools/stage2_synthetic_short.py --out /tmp/stage2_short
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(HERE)


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="/tmp/stage2_short", help="work folder")
    p.add_argument("--world", help="existing synthetic world (default OUT/world, rendered)")
    p.add_argument("--scenes", type=int, default=6)
    p.add_argument("--size", default="80x160", help="HxW of the world")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--teacher", help="stage-1 teacher (run/model folder); default: train one")
    p.add_argument("--teacher-steps", type=int, default=150)
    p.add_argument("--student-steps", type=int, default=80)
    p.add_argument("--variant", default="v3", choices=("v1", "v2", "v3", "v4"))
    p.add_argument("--batch", type=int, default=2, help="student batch (paper: 4)")
    p.add_argument("--crop", default="64x128", help="training crop HxW (paper 320x896)")
    p.add_argument("--patch", default="48x96", help="challenging patch HxW (paper 224x640)")
    p.add_argument("--lr", type=float, default=1e-4)
    return p.parse_args(argv)


def hw(text):
    h, w = text.lower().split("x")
    return int(h), int(w)


def evaluate(model, root):
    from flow2stereo_tf.config import EvalConfig
    from flow2stereo_tf.data.kitti import eval_samples
    from flow2stereo_tf.evaluate import evaluate_model

    cfg = EvalConfig(height=0, width=0)  # native size padded to 64 (the world is small)
    return evaluate_model(model, eval_samples(root, "synthetic"), cfg, progress=False,
                          dataset="synthetic")


def main(argv=None) -> int:
    args = parse_args(argv)
    from flow2stereo_tf.checkpoint import load_model
    from flow2stereo_tf.config import Config
    from flow2stereo_tf.data.kitti import find_multiview_samples
    from flow2stereo_tf.data.synthetic import render_world
    from flow2stereo_tf.proxies import generate_proxies
    from flow2stereo_tf.stage2 import StudentTask
    from flow2stereo_tf.train import train

    os.makedirs(args.out, exist_ok=True)
    timings = {}
    t0 = time.perf_counter()
    root = args.world or os.path.join(args.out, "world")
    if not os.path.isfile(os.path.join(root, "world.json")):
        render_world(root, scenes=args.scenes, size=hw(args.size), seed=args.seed,
                     correspondences="none", workers=1)
    timings["world"] = time.perf_counter() - t0
    ch, cw = hw(args.crop)
    ph, pw = hw(args.patch)

    teacher = args.teacher
    t = time.perf_counter()
    if teacher is None:
        teacher = os.path.join(args.out, "teacher")
        tcfg = Config.from_ini(os.path.join(REPO, "configs", "synthetic_tiny.ini")).override({
            "data.root": root, "data.crop_height": ch, "data.crop_width": cw,
            "train.steps": args.teacher_steps, "train.checkpoint_every": 50,
            "train.log_every": 25, "train.image_summary_every": 0, "train.seed": args.seed})
        train(tcfg, teacher, progress=False)
    timings["teacher"] = time.perf_counter() - t

    samples = list(find_multiview_samples(root, "training"))
    proxy_dir = os.path.join(args.out, "proxies")
    t = time.perf_counter()
    teacher_model = load_model(teacher)
    generate_proxies(teacher_model, samples, proxy_dir, progress=False)
    timings["proxies"] = time.perf_counter() - t

    scfg = Config.from_ini(os.path.join(REPO, "configs", f"stage2_{args.variant}.ini")).override({
        "data.dataset": "synthetic", "data.root": root, "data.splits": "training",
        "data.crop_height": ch, "data.crop_width": cw,
        "self_supervision.teacher_checkpoint": teacher, "self_supervision.proxy_dir": proxy_dir,
        "self_supervision.patch_height": ph, "self_supervision.patch_width": pw,
        "train.batch_size": args.batch, "train.steps": args.student_steps,
        "train.learning_rate": args.lr, "train.checkpoint_every": 40, "train.log_every": 10,
        "train.image_summary_every": 0, "train.seed": args.seed, "train.deterministic": True})
    student_dir = os.path.join(args.out, f"student_{args.variant}")
    t = time.perf_counter()
    result = train(scfg, student_dir, task=StudentTask(scfg, samples=samples), progress=False)
    timings["student"] = time.perf_counter() - t

    t = time.perf_counter()
    rows = {"teacher": evaluate(teacher_model, root), "student": evaluate(load_model(student_dir), root)}
    timings["eval"] = time.perf_counter() - t

    keys = ("EPE-all", "EPE-noc", "EPE-occ")
    lines = [f"stage 2 ({args.variant}) on the synthetic world {args.size}, {args.scenes} scenes, "
             f"{len(samples)} training samples; teacher {teacher}; student {args.student_steps} steps "
             f"at batch {args.batch}",
             f"{'model':<9} | " + " | ".join(f"flow {k:<7}" for k in keys) + " | "
             + " | ".join(f"disp {k:<7}" for k in keys),
             "-" * 110]
    for name, r in rows.items():
        f = " | ".join(f"{r['flow'][k]:>12.3f}" for k in keys)
        d = " | ".join(f"{r['stereo'][k]:>12.3f}" for k in keys)
        lines.append(f"{name:<9} | {f} | {d}")
    first, last = result.metrics[0], result.metrics[-1]
    lines.append(f"L_s {first['self_supervision']:.4f} (step {first['step']}) -> "
                 f"{last['self_supervision']:.4f} (step {last['step']})")
    lines.append("seconds: " + ", ".join(f"{k} {v:.0f}" for k, v in timings.items()))
    text = "\n".join(lines)
    print(text)
    with open(os.path.join(args.out, f"table_{args.variant}.txt"), "w", encoding="utf-8") as fh:
        fh.write(text + "\n")
    with open(os.path.join(args.out, f"results_{args.variant}.json"), "w", encoding="utf-8") as fh:
        json.dump({"rows": rows, "metrics": result.metrics, "seconds": timings}, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
