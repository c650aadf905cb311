#!/bin/bash
# driver5: the oracle at 4800 steps (resumable from its last checkpoint); records left in
# /work/runs/s2kg (NOCOMMIT) and committed by hand with the tables they fill.
H=/work/shared/bin/heavy
R=/work/runs/s2kg
NOCOMMIT=1 $H $R/steps_b.sh oracle4800
echo "=== $(date -u +%FT%TZ) driver5 done"
