#!/bin/bash
# driver14 (replaces driver13 before it started): the oracle's lever "patch64x136" (the student's patch with all 64
# rows of the crop, 1200 steps), the stereo bias of the models on training windows (with the lever's model),
# then teacher L_p4800's control at 4800 steps; each its own heavy call, NOCOMMIT.
NOCOMMIT=1 /work/shared/bin/heavy /work/runs/s2kg/steps_i.sh oracle1200_patch64
echo "=== $(date -u +%FT%TZ) driver14: oracle1200_patch64 done"
cd /work/main && /work/shared/bin/heavy python -m tools.experiments.stereo_bias --world /work/runs/s2kg/warm/world --window 45x136,64x136,64x192,64x256 --model control4800=/work/runs/s2kg/stage2/L_p_control_seed0_4800steps --model oracle4800=/work/runs/s2kg/stage2/oracle_v3_seed0_4800steps --model oracle1200=/work/runs/s2kg/stage2/oracle_v3_seed0_1200steps --model oracle1200_patch64x136=/work/runs/s2kg/stage2/oracle_v3_patch64x136_seed0_1200steps --model v3_4800=/work/runs/s2kg/stage2/L_p_v3_seed0_4800steps --model L_p4800_control1200=/work/runs/s2kg/stage2/L_p4800_control_seed0_1200steps --model L_p4800_v3_1200=/work/runs/s2kg/stage2/L_p4800_v3_seed0_1200steps --model L_p4800_v3_4800=/work/runs/s2kg/stage2/L_p4800_v3_seed0_4800steps --json /work/runs/s2kg/stage2_stereo_bias_windows.json > /work/runs/s2kg/stereo_bias_windows.log 2>&1
echo "=== $(date -u +%FT%TZ) driver14: stereo_bias windows done"
NOCOMMIT=1 /work/shared/bin/heavy /work/runs/s2kg/steps_i.sh t4800_control4800
echo "=== $(date -u +%FT%TZ) driver14: t4800_control4800 done"
