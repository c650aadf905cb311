#!/bin/bash
# The bf16 A/B at the warm scale (3000 teacher steps, 1000 student steps; about 37 min per seed
# and both precisions on the idle Zen 5), one heavy call per run so tests can go between them,
# from the worktree /work/wt44 (fixed commit); every finished run is kept in OUT/result.json and
# skipped on a rerun (an interrupted one starts again).
H=/work/shared/bin/heavy
R=/work/runs/bf16ab_warm
cd /work/wt44 || exit 1
for seed in 0 1 2; do
  for prec in float32 mixed_bfloat16; do
    echo "=== $(date -u +%FT%TZ) start seed $seed $prec"
    $H python -m tools.experiments.bf16_training_ab $R/world $R/out $prec --seeds $seed --scale warm --student
    echo "=== $(date -u +%FT%TZ) end seed $seed $prec rc=$?"
  done
done
