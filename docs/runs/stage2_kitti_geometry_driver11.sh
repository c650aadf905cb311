#!/bin/bash
# driver11: the v3 student of teacher L_p4800's targets, 1200 steps (NOCOMMIT), then the warm bf16 A/B driver again (it resumes float32 seed 0 at its checkpoint).
NOCOMMIT=1 /work/shared/bin/heavy /work/runs/s2kg/steps_g.sh t4800_v3_1200
echo "=== $(date -u +%FT%TZ) driver11: t4800_v3_1200 done"
cd /work/runs/bf16ab_warm && ./driver.sh >> driver.log 2>&1
echo "=== $(date -u +%FT%TZ) driver11: bf16 driver done"
