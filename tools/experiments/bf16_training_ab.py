"""A/B: does a mixed_bfloat16 teacher learn as a float32 one does?  (docs/runs/bf16_training_ab.json)

    python -m tools.experiments.bf16_training_ab WORLD OUT float32 mixed_bfloat16

The CPU recipe's "short" scale (300 steps of L_p at 64x192, lr 3e-4, no masks), the same seed and
world for each precision; prints minutes, flow EPE-noc and D1-all and writes OUT/result_*.json.
"""
import sys
import time

from flow2stereo_tf.data.datasets import eval_samples
from flow2stereo_tf.demo.records import write_record
from flow2stereo_tf.training import recipes
from tools.lab.runs import metrics, train_and_evaluate

world, out = sys.argv[1], sys.argv[2]
precisions = sys.argv[3:]
res = {}
for prec in precisions:
    cfg = recipes.teacher_config(recipes.get_scale("short"), world, seed=0).override({"train.precision": prec})
    t = time.time()
    m = train_and_evaluate(cfg, f"{out}/{prec}", eval_samples(world, "synthetic"), predictor="model", dataset="")
    res[prec] = {"minutes": (time.time() - t) / 60, **metrics(m)}
    print(prec, res[prec]["minutes"], m["flow"]["EPE-noc"], m["stereo"]["D1-all"], flush=True)
    write_record(f"{out}/result_{'_'.join(precisions)}.json", res, allow_nan=True)
