#!/bin/bash
# driver7: after driver6 (control 4800), the v3 student of 4800 steps from the teacher's targets
# (the run that answers the goal against control 4800; about 42 min at 1.9 steps/s, resumable);
# records left in /work/runs/s2kg (NOCOMMIT), committed by hand with the tables.
H=/work/shared/bin/heavy
R=/work/runs/s2kg
while pgrep -f driver6.sh > /dev/null; do sleep 20; done
NOCOMMIT=1 $H $R/steps_d.sh v3_4800
echo "=== $(date -u +%FT%TZ) driver7 done"
