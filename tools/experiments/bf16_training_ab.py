"""A/B: does a mixed-precision teacher from random weights learn as a float32 one does?

    python -m tools.experiments.bf16_training_ab WORLD OUT [PRECISION ...] [--seeds 0,1,2] [--scale short]

For each seed and precision (default float32 and mixed_bfloat16): the CPU recipe's teacher at
``--scale`` (``short``: 300 steps of L_p at 64x192, lr 3e-4, no masks; the world is rendered if
WORLD is missing), trained and evaluated on WORLD's evaluation split.  Prints minutes, flow
EPE-noc and stereo D1-all per run, and per precision the mean and half the range over the seeds
and the change against float32's mean; writes OUT/result_<precisions>.json (rewritten after every
run; finished runs are skipped on a re-run).  The 16-bit networks keep the float32 flow path
(``networks.precision``).  Meant for a CPU with native bf16 (AMX or AVX512_BF16): emulated bf16
(AVX2 only) runs 8-10x slower.  docs/runs/bf16_training_ab.json is the one-seed run of the
network before the float32 flow path.
"""
import argparse
import os
import sys
import time

import numpy as np

from flow2stereo_tf.atomic import read_json
from flow2stereo_tf.data.datasets import eval_samples
from flow2stereo_tf.demo.records import write_record
from flow2stereo_tf.demo.world import ensure_world
from flow2stereo_tf.training import recipes
from tools.lab.runs import metrics, train_and_evaluate

KEYS = (("flow", "EPE-noc"), ("stereo", "D1-all"))


def summary(runs: dict) -> dict:
    """Per precision: mean and half the range over seeds of flow EPE-noc and stereo D1-all,
    and the relative change of the mean against float32's."""
    out = {}
    for prec, by_seed in runs.items():
        out[prec] = {}
        for part, key in KEYS:
            values = np.array([r[part][key] for r in by_seed.values()])
            out[prec][f"{part} {key}"] = {"mean": float(values.mean()),
                                          "half_range": float(np.ptp(values) / 2), "seeds": len(values)}
    if "float32" in out:
        for prec, rows in out.items():
            for name, row in rows.items():
                ref = out["float32"][name]["mean"]
                row["change_vs_float32"] = (row["mean"] - ref) / ref
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("world")
    p.add_argument("out")
    p.add_argument("precisions", nargs="*", default=["float32", "mixed_bfloat16"])
    p.add_argument("--seeds", default="0,1,2")
    p.add_argument("--scale", default="short")
    args = p.parse_args(argv)
    scale = recipes.get_scale(args.scale)
    ensure_world(args.world, scale, seed=0, correspondences="none")
    result_path = os.path.join(args.out, f"result_{'_'.join(args.precisions)}.json")
    runs = {}
    if os.path.isfile(result_path):
        runs = {prec: {int(s): r for s, r in by_seed.items()}
                for prec, by_seed in read_json(result_path).get("runs", {}).items()}
    for seed in [int(s) for s in args.seeds.split(",") if s]:
        for prec in args.precisions:
            if seed in runs.get(prec, {}):
                continue
            cfg = recipes.teacher_config(scale, args.world, seed=seed).override({"train.precision": prec})
            t = time.time()
            m = train_and_evaluate(cfg, os.path.join(args.out, f"{prec}_seed{seed}"),
                                   eval_samples(args.world, "synthetic"), predictor="model", dataset="")
            runs.setdefault(prec, {})[seed] = {"minutes": (time.time() - t) / 60, **metrics(m)}
            print(prec, seed, f"{runs[prec][seed]['minutes']:.1f} min", m["flow"]["EPE-noc"],
                  m["stereo"]["D1-all"], flush=True)
            write_record(result_path, {"scale": args.scale, "runs": runs, "summary": summary(runs)},
                         allow_nan=True)
    for prec, rows in summary(runs).items():
        print(prec, {k: (round(v["mean"], 3), round(v["half_range"], 3),
                         round(v.get("change_vs_float32", 0.0), 3)) for k, v in rows.items()})
    return 0


if __name__ == "__main__":
    sys.exit(main())
