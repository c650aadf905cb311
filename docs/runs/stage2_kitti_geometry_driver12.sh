#!/bin/bash
# driver12: teacher L_p4800's v3 student at 4800 steps, then its control at 4800 steps (each its own heavy call, NOCOMMIT).
NOCOMMIT=1 /work/shared/bin/heavy /work/runs/s2kg/steps_h.sh t4800_v3_4800
echo "=== $(date -u +%FT%TZ) driver12: t4800_v3_4800 done"
NOCOMMIT=1 /work/shared/bin/heavy /work/runs/s2kg/steps_h.sh t4800_control4800
echo "=== $(date -u +%FT%TZ) driver12: t4800_control4800 done"
