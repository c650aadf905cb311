#!/bin/bash
# driver4: the control at 1200 steps (the yardstick of the oracle's 1200-step row), after
# driver3's control_s12; oracle4800 is left for a later call (resumable).
H=/work/shared/bin/heavy
R=/work/runs/s2kg
$H $R/steps_b.sh control1200
echo "=== $(date -u +%FT%TZ) driver4 done"
