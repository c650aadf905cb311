#!/bin/bash
# driver7: after driver6 (control 4800), the batched-vs-separate stage-1 step bench (from the
# worktree /work/wt44 at a fixed commit, about 8 min); then, started by hand after the session's
# CI, driver8 (the v3 student of 4800 steps).
H=/work/shared/bin/heavy
while pgrep -f driver6.sh > /dev/null; do sleep 20; done
[ -e /work/runs/bench_pairs_zen5.json ] || (cd /work/wt44 && $H python -m tools.bench \
  --only stage1_step_fp32,stage1_separate_fp32 --train-rounds 5 --repeats 10 \
  --json /work/runs/bench_pairs_zen5.json > /work/runs/bench_pairs_zen5.log 2>&1)
echo "=== $(date -u +%FT%TZ) driver7 done"
