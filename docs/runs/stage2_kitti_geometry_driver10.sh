#!/bin/bash
# driver10: is the 4800-step control a converged teacher? Its own stage 1 continued 1200 steps
# (teacher L_p4800; its eval and targets first), NOCOMMIT; then the warm bf16 A/B driver.
NOCOMMIT=1 /work/shared/bin/heavy /work/runs/s2kg/steps_f.sh t4800_control1200
echo "=== $(date -u +%FT%TZ) driver10: t4800_control1200 done"
cd /work/runs/bf16ab_warm && ./driver.sh > driver.log 2>&1
echo "=== $(date -u +%FT%TZ) driver10: bf16 driver done"
