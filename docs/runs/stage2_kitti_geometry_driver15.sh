#!/bin/bash
# driver15 (replaces driver14 after its stereo_bias call started): the v3 student of teacher L_p4800 with the
# lever "patch64x136" (1200 steps), then teacher L_p4800's control at 4800 steps; each its own heavy call, NOCOMMIT.
NOCOMMIT=1 /work/shared/bin/heavy /work/runs/s2kg/steps_j.sh t4800_v3_1200_patch64
echo "=== $(date -u +%FT%TZ) driver15: t4800_v3_1200_patch64 done"
NOCOMMIT=1 /work/shared/bin/heavy /work/runs/s2kg/steps_j.sh t4800_control4800
echo "=== $(date -u +%FT%TZ) driver15: t4800_control4800 done"
