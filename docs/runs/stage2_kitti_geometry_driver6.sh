#!/bin/bash
# driver6: the control at 4800 steps (the oracle 4800's yardstick; about 2 h, resumable from its
# last checkpoint); records left in /work/runs/s2kg (NOCOMMIT), committed by hand with the tables.
H=/work/shared/bin/heavy
R=/work/runs/s2kg
NOCOMMIT=1 $H $R/steps_c.sh control4800
echo "=== $(date -u +%FT%TZ) driver6 done"
