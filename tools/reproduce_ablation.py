"""Reproduce the paper's ablation (Table 3, and Table 2's stereo columns) end to end.

    python tools/reproduce_ablation.py --scale cpu [--out runs/ablation] [--root DIR] [--seed 0]
    python tools/reproduce_ablation.py --scale paper --root /data/kitti --eval-root /data/kitti_eval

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
import json
import os
import sys
import time

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")

from flow2stereo_tf.config import Config  # noqa: E402
from flow2stereo_tf.training import recipes  # noqa: E402

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CONFIGS = os.path.join(REPO, "configs")

TEACHERS = [("L_p", "stage1_lp"), ("L_p+L_q", "stage1_lp_lq"), ("L_p+L_t", "stage1_lp_lt"),
            ("L_p+L_q+L_t", "stage1_lp_lq_lt")]
STUDENTS = [("v1", "stage2_v1"), ("v2", "stage2_v2"), ("v3", "stage2_v3"), ("v4", "stage2_v4")]

# The CPU scales are those of the one recipe (flow2stereo_tf/training/recipes.py); "paper" runs
# configs/ as they are on the KITTI root given by --root.
CPU_SCALES = ("tiny", "short", "cpu")
SCALE_CHOICES = CPU_SCALES + ("paper",)


def log(msg):
    print(f"[ablation] {msg}", file=sys.stderr, flush=True)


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


def evaluate_once(name, model_dir, samples, config, cache):
    from flow2stereo_tf.evaluation.loop import evaluate_model
    from flow2stereo_tf.networks.model_io import load_model
    path = os.path.join(model_dir, "ablation_eval.json")
    if os.path.isfile(path):
        with open(path) as f:
            cache[name] = json.load(f)
        return cache[name]
    log(f"evaluating {name}")
    res = evaluate_model(load_model(model_dir), samples, config.eval, dataset="ablation",
                         predictor=name, progress=False)
    with open(path, "w") as f:
        json.dump(res, f, indent=1)
    cache[name] = res
    return res


def claims(results):
    """The paper's claims about Table 3 (flow) / Table 2 (stereo), checked on our numbers."""
    f = lambda row, k: results[row]["flow"][k]
    s = lambda row, k: results[row]["stereo"][k]
    out = []

    def claim(text, holds, numbers):
        out.append({"claim": text, "holds": bool(holds), "numbers": numbers})

    base = f("L_p", "EPE-noc")
    for row in ("L_p+L_q", "L_p+L_t", "L_p+L_q+L_t"):
        claim(f"geometric constraints ({row}) lower flow EPE-noc vs L_p alone",
              f(row, "EPE-noc") < base, f"{f(row, 'EPE-noc'):.3f} vs {base:.3f}")
    teacher = results["best teacher"]
    v3 = results["v3"]
    drop_all = 1 - v3["flow"]["EPE-all"] / teacher["flow"]["EPE-all"]
    drop_occ = 1 - v3["flow"]["EPE-occ"] / teacher["flow"]["EPE-occ"]
    claim("self-supervision v3 lowers EPE-all and EPE-occ strongly (>= 10 %) vs its teacher",
          drop_all >= 0.10 and drop_occ >= 0.10,
          f"EPE-all {teacher['flow']['EPE-all']:.3f} -> {v3['flow']['EPE-all']:.3f} ({drop_all:+.1%} drop), "
          f"EPE-occ {teacher['flow']['EPE-occ']:.3f} -> {v3['flow']['EPE-occ']:.3f} ({drop_occ:+.1%} drop)")
    claim("v3 beats v1 and v2 (flow EPE-all)",
          f("v3", "EPE-all") < min(f("v1", "EPE-all"), f("v2", "EPE-all")),
          f"v1 {f('v1', 'EPE-all'):.3f}, v2 {f('v2', 'EPE-all'):.3f}, v3 {f('v3', 'EPE-all'):.3f}")
    claim("v4 (geometric constraints in stage 2) is not better than v3 (flow EPE-all)",
          f("v4", "EPE-all") >= f("v3", "EPE-all"),
          f"v4 {f('v4', 'EPE-all'):.3f} vs v3 {f('v3', 'EPE-all'):.3f}")
    claim("the L_p+L_q+L_t model gives better disparity than its L_p-only version (D1-all)",
          s("L_p+L_q+L_t", "D1-all") < s("L_p", "D1-all"),
          f"{s('L_p+L_q+L_t', 'D1-all'):.2f}% vs {s('L_p', 'D1-all'):.2f}%")
    claim("the final model (v3 student) gives better disparity than the L_p-only teacher (D1-all)",
          s("v3", "D1-all") < s("L_p", "D1-all"),
          f"{s('v3', 'D1-all'):.2f}% vs {s('L_p', 'D1-all'):.2f}%")
    return out


def check_records(paths) -> int:
    """Print the claims of tools/ablation_claims.py on each record (by its schema)."""
    from ablation_claims import format_claims, stage1_claims, stage2_claims
    for path in paths:
        with open(path, encoding="utf-8") as f:
            record = json.load(f)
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

    from flow2stereo_tf.data.datasets import eval_samples
    from flow2stereo_tf.data.kitti import find_multiview_samples
    from flow2stereo_tf.evaluation.baselines import baseline_results
    from flow2stereo_tf.evaluation.tables import format_table, write_all
    from flow2stereo_tf.networks.model_io import load_model
    from flow2stereo_tf.training.loop import train
    from flow2stereo_tf.training.teacher_targets import generate_proxies

    start = time.perf_counter()
    out = os.path.abspath(args.out)
    os.makedirs(out, exist_ok=True)
    scale = recipes.get_scale(args.scale) if args.scale in CPU_SCALES else None
    root = args.root
    if not root:
        if scale is None:
            raise SystemExit("--scale paper needs --root (a KITTI multi-view root)")
        from flow2stereo_tf.data.synthetic import render_world
        root = os.path.join(out, "world")
        if not os.path.isfile(os.path.join(root, "world.json")):
            h, w = scale.world_size
            log(f"rendering {scale.scenes} scenes {h}x{w} ({scale.difficulty}) -> {root}")
            render_world(root, scenes=scale.scenes, size=scale.world_size, seed=args.seed,
                         difficulty=scale.difficulty, correspondences="none", workers=2,
                         progress=True)
    eval_dataset = args.eval_dataset or ("kitti2015" if scale is None else "synthetic")
    samples = eval_samples(args.eval_root or root, eval_dataset)
    results, times = {}, {}

    for name, cfg_name in TEACHERS:
        run = os.path.join(out, cfg_name)
        cfg = teacher_run_config(cfg_name, scale, root, args.seed)
        t0 = time.perf_counter()
        log(f"teacher {name}: {cfg.train.steps} steps")
        train(cfg, run, progress=True, log=log)
        times[name] = time.perf_counter() - t0
        evaluate_once(name, run, samples, cfg, results)

    best_name, best_cfg = min(TEACHERS, key=lambda t: results[t[0]]["flow"]["EPE-noc"])
    best_run = os.path.join(out, best_cfg)
    results["best teacher"] = results[best_name]
    log(f"best teacher (lowest EPE-noc): {best_name}")
    proxy_dir = os.path.join(out, "proxies_" + best_cfg)
    proxy_samples = find_multiview_samples(root, ("training",) if scale else ("training", "testing"))
    generate_proxies(load_model(best_run), proxy_samples, proxy_dir, progress=True,
                     teacher_name=best_run, log=log)

    for name, cfg_name in STUDENTS:
        run = os.path.join(out, cfg_name)
        cfg = student_run_config(cfg_name, scale, root, best_run, proxy_dir, args.seed)
        t0 = time.perf_counter()
        log(f"student {name}: {cfg.train.steps} steps")
        train(cfg, run, progress=True, log=log)
        times[name] = time.perf_counter() - t0
        evaluate_once(name, run, samples, cfg, results)

    cfg_eval = Config().override({"eval.height": 0, "eval.width": 0}).eval
    base_path = os.path.join(out, "baselines.json")
    if os.path.isfile(base_path):
        with open(base_path) as f:
            base = json.load(f)
    else:
        base = baseline_results(samples, cfg_eval, dataset=eval_dataset, progress=False,
                                num_disparities=64 if scale else 128)
        with open(base_path, "w") as f:
            json.dump(base, f, indent=1)
    results.update(base)

    order = ["zero_flow", "opencv"] + [n for n, _ in TEACHERS] + [n for n, _ in STUDENTS]
    labels = {"zero_flow": "Zero flow", "opencv": "OpenCV DIS / SGBM"}
    labels.update({n: f"stage 1: {n}" for n, _ in TEACHERS})
    labels.update({n: f"stage 2 {n} (teacher {best_name})" for n, _ in STUDENTS})
    rows = [(labels[k], results[k]) for k in order]
    title = f"Ablation (Table 3 flow / Table 2 stereo columns), scale {args.scale}, data {eval_dataset}"
    write_all(out, "ablation", rows, title=title)
    checked = claims(results)
    seconds = time.perf_counter() - start
    with open(os.path.join(out, "ablation.json"), "w") as f:
        json.dump({"results": results, "claims": checked, "seconds": seconds, "scale": args.scale,
                   "train_seconds": times, "best_teacher": best_name}, f, indent=1)
    print(format_table(rows, title=title))
    print("\nThe paper's claims on these numbers:")
    for c in checked:
        tag = {True: "HOLDS", False: "DOES NOT HOLD"}.get(c["holds"], "NOT MEASURED")
        print(f"  [{tag}] {c['claim']}: {c['numbers']}")
    print(f"\ntotal {seconds / 60:.1f} min; outputs in {out}")


if __name__ == "__main__":
    raise SystemExit(main())
