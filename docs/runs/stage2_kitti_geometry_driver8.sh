#!/bin/bash
# driver8: the v3 student of 4800 steps from the teacher's targets (the run that answers the goal
# against control 4800; about 42 min at 1.9 steps/s, checkpoints every 1200 steps, resumable);
# records left in /work/runs/s2kg (NOCOMMIT), committed by hand with the tables.
NOCOMMIT=1 /work/shared/bin/heavy /work/runs/s2kg/steps_d.sh v3_4800
echo "=== $(date -u +%FT%TZ) driver8 done"
