#!/bin/bash
# After driver8 (v3 4800): the predict trace bench (one heavy call, ~2 min), the oracle 1200 with
# stage 2's photometric term (the stereo lever; ~16 min, NOCOMMIT), then the warm bf16 A/B driver.
H=/work/shared/bin/heavy
cd /work/wtb || exit 1
echo "=== $(date -u +%FT%TZ) start trace bench (wtb at $(git rev-parse --short HEAD))"
$H python -m tools.bench --only predict_trace,predict_eager --user-size 375x1242,720x1280 --repeats 5 \
   --checkpoint /work/runs/s2kg/warm/teacher --json /work/runs/trace_bench/bench_predict_trace_zen5.json
echo "=== $(date -u +%FT%TZ) end trace bench rc=$?"
NOCOMMIT=1 $H /work/runs/s2kg/steps_e.sh oracle1200_photo >> /work/runs/s2kg/driver9.log 2>&1
echo "=== $(date -u +%FT%TZ) end oracle1200_photo rc=$?"
cd /work/runs/bf16ab_warm && ./driver.sh > driver.log 2>&1
echo "=== $(date -u +%FT%TZ) bf16 driver done"
