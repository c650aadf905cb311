#!/bin/bash
# driver3: after driver2's oracle_lr, the remaining runs in groups (one heavy call per group:
# helpers' heavy jobs starved single steps); seed-0 comparison first.
H=/work/shared/bin/heavy
R=/work/runs/s2kg

$H $R/steps.sh control_s0 fills v3_s0
$H $R/steps.sh v2_s0 v4_s0 oracle_lr
$H $R/steps.sh oracle1200
$H $R/steps.sh v3v2_s1
$H $R/steps.sh v3v2_s2
$H $R/steps.sh control_s12
$H $R/steps.sh oracle4800
echo "=== $(date -u +%FT%TZ) driver3 done"
