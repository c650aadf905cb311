"""Stage 1 in the paper's setting: continue one warm L_p teacher with and without L_q / L_t.

    python -m tools.experiments.constraint_branches --warm runs/warm_teacher [--steps 1000] [--seeds 0,1,2]
        [--reductions sum,mean] [--out runs/constraints] [--record docs/runs/stage1_constraints.json]

Branches (masks on, from the warm checkpoint's weights; a fresh optimizer and learning-rate
schedule per branch): L_p, L_p+L_q, L_p+L_t, L_p+L_q+L_t at the paper's weights (0.1, 0.2), for
each seed (data order) and each ``loss.geometric_reduction`` (``--lambda-scale`` and
``--geometric-masks in_frame`` are tries beyond the paper's setting, named in the folder).  Every branch is a run folder
under ``--out`` and is evaluated once on the world's KITTI-style pairs; re-running skips what is
done and resumes an interrupted branch.  The record (``--record``) has the schema
``{"world", "warm_teacher", "baselines", "branches": [{"loss", "geometric_reduction", "seed",
"steps", "flow", "stereo"}]}`` plus the mean and spread of each loss / reduction.
"""
from __future__ import annotations

import argparse
import json
import os

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")

from flow2stereo_tf.atomic import read_json  # noqa: E402
from flow2stereo_tf.config import CONFIG_FILENAME, Config  # noqa: E402
from flow2stereo_tf.data.datasets import eval_samples  # noqa: E402
from flow2stereo_tf.demo.cache import cached  # noqa: E402
from flow2stereo_tf.demo.logger import logger  # noqa: E402
from flow2stereo_tf.demo.records import write_record  # noqa: E402
from flow2stereo_tf.demo.runs import evaluate, train_run  # noqa: E402
from flow2stereo_tf.training import recipes  # noqa: E402
from tools.lab.claims import SETTING_DEFAULTS, SETTING_FIELDS  # noqa: E402
from tools.lab.runs import gather  # noqa: E402
from tools.lab.seeds import seed_summary  # noqa: E402

LOSSES = {"L_p": (0.0, 0.0), "L_p+L_q": (0.1, 0.0), "L_p+L_t": (0.0, 0.2),
          "L_p+L_q+L_t": (0.1, 0.2)}
REPORTED = {"flow": ("EPE-noc", "EPE-occ", "Fl-noc"), "stereo": ("EPE-noc", "D1-all")}

log = logger("branches")


def branch_config(warm: Config, warm_dir: str, loss: str, reduction: str, seed: int,
                  steps: int, scale: float = 1.0, masks: str = "confident",
                  precision: str = "float32") -> Config:
    """The warm teacher's config, continued with masks on and the branch's constraint weights
    (the paper's, times ``scale``) on the pixels of ``loss.geometric_masks = masks``."""
    w_q, w_t = (scale * w for w in LOSSES[loss])
    return warm.override({
        "train.init_checkpoint": warm_dir, **recipes.run_length(steps), "train.seed": seed,
        "train.no_occlusion_steps": 0, "train.geometric_start_step": 0,
        "train.checkpoint_every": max(steps // 4, 1),
        "train.precision": precision, "train.jit_compile": "auto",
        "loss.weight_quadrilateral": w_q, "loss.weight_triangle": w_t,
        "loss.geometric_reduction": reduction, "loss.geometric_masks": masks})


def summarise(branches):
    """Mean and spread (max - min over seeds) of the reported metrics per setting
    (``tools.lab.claims.SETTING_FIELDS``)."""
    return seed_summary(branches, SETTING_FIELDS, REPORTED, defaults=SETTING_DEFAULTS)


def branch_name(loss, reduction, seed, args) -> str:
    """The branch's run folder: the setting, with every try beyond the paper's named."""
    name = f"{loss.replace('+', '_')}_{reduction}_seed{seed}"
    if args.lambda_scale != 1.0 and loss != "L_p":
        name += f"_lambda_x{args.lambda_scale:g}"
    if args.geometric_masks != "confident" and loss != "L_p":
        name += f"_{args.geometric_masks}"
    if args.precision != "float32":
        name += "_bf16"
    return name


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--warm", required=True, help="the tools/warm_teacher.py output folder")
    p.add_argument("--out", default="runs/constraints")
    p.add_argument("--steps", type=int, default=1000)
    p.add_argument("--seeds", default="0,1,2")
    p.add_argument("--reductions", default="sum,mean")
    p.add_argument("--losses", default=",".join(LOSSES))
    p.add_argument("--lambda-scale", type=float, default=1.0,
                   help="multiply the paper's lambda_1 = 0.1, lambda_2 = 0.2 (a try, not the paper)")
    p.add_argument("--geometric-masks", default="confident", choices=("confident", "in_frame"),
                   help="loss.geometric_masks of the constraint branches (in_frame: a try, not the paper)")
    p.add_argument("--precision", default="float32", choices=("float32", "mixed_bfloat16"),
                   help="train.precision of every branch (mixed_bfloat16: a speed try, named in the folder)")
    p.add_argument("--record", default="", help="also write the record here (e.g. docs/runs/...)")
    args = p.parse_args(argv)

    warm_dir = os.path.join(os.path.abspath(args.warm), "teacher")
    warm_record = read_json(os.path.join(os.path.abspath(args.warm), "warm_teacher.json"))
    warm = Config.from_ini(os.path.join(warm_dir, CONFIG_FILENAME))
    samples = eval_samples(warm.data.root, "synthetic")
    out = os.path.abspath(args.out)
    os.makedirs(out, exist_ok=True)
    branches = []
    for reduction in args.reductions.split(","):
        for seed in (int(s) for s in args.seeds.split(",")):
            for loss in args.losses.split(","):
                name = branch_name(loss, reduction, seed, args)
                run = os.path.join(out, name)

                def branch(loss=loss, reduction=reduction, seed=seed, name=name, run=run):
                    cfg = branch_config(warm, warm_dir, loss, reduction, seed, args.steps,
                                        args.lambda_scale, args.geometric_masks, args.precision)
                    log(f"{name}: {args.steps} steps")
                    train_run(cfg, run, log=log)
                    m = evaluate(run, samples, cfg.eval, name)
                    return {"loss": loss, "geometric_reduction": reduction, "seed": seed,
                            "lambda_scale": args.lambda_scale if loss != "L_p" else 1.0,
                            "geometric_masks": cfg.loss.geometric_masks,
                            "precision": cfg.train.precision,
                            "weight_quadrilateral": cfg.loss.weight_quadrilateral,
                            "weight_triangle": cfg.loss.weight_triangle,
                            "steps": args.steps, "flow": m["flow"], "stereo": m["stereo"]}
                cached(os.path.join(run, "branch_eval.json"), branch, allow_nan=False)
                # Every branch under --out, this call's and earlier calls' (other settings).
                branches = gather(os.path.join(out, "*", "branch_eval.json"))
                write_record([os.path.join(out, "stage1_constraints.json"), args.record],
                             {"world": warm_record.get("world"),
                              "warm_teacher": warm_record.get("warm_teacher"),
                              "baselines": warm_record.get("baselines"),
                              "branches": branches, "summary": summarise(branches)}, argv)
    for row in summarise(branches):
        log(json.dumps(row))


if __name__ == "__main__":
    main()
