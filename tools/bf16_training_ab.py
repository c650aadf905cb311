"""A/B: does a mixed_bfloat16 teacher learn as a float32 one does?  (docs/runs/bf16_training_ab.json)

    python tools/bf16_training_ab.py WORLD OUT float32 mixed_bfloat16

The CPU recipe's "short" scale (300 steps of L_p at 64x192, lr 3e-4, no masks), the same seed and
world for each precision; prints minutes, flow EPE-noc and D1-all and writes OUT/result_*.json.
"""
import json
import sys
import time

from flow2stereo_tf.data.datasets import eval_samples
from flow2stereo_tf.evaluation.loop import evaluate_model
from flow2stereo_tf.networks.model_io import load_model
from flow2stereo_tf.training import recipes
from flow2stereo_tf.training.loop import train

world, out = sys.argv[1], sys.argv[2]
precisions = sys.argv[3:]
res = {}
for prec in precisions:
    cfg = recipes.teacher_config(recipes.get_scale("short"), world, seed=0).override({"train.precision": prec})
    t = time.time()
    train(cfg, f"{out}/{prec}", progress=False)
    m = evaluate_model(load_model(f"{out}/{prec}"), eval_samples(world, "synthetic"), cfg.eval, progress=False)
    res[prec] = {"minutes": (time.time() - t) / 60, "flow": m["flow"], "stereo": m["stereo"]}
    print(prec, res[prec]["minutes"], m["flow"]["EPE-noc"], m["stereo"]["D1-all"], flush=True)
    json.dump(res, open(f"{out}/result_{'_'.join(precisions)}.json", "w"), indent=1)
