#!/bin/bash
# Run the named stage-2 steps in order (inside one heavy call), committing the records after each.
R=/work/runs/s2kg
T=$R/warm/teacher
S2="python -m tools.stage2_variants --world $R/warm/world --out $R/stage2 --scale kitti_geometry --batch 4 --record $R/stage2_kitti_geometry.json"
commit() {
  [ -n "$NOCOMMIT" ] && { echo "NOCOMMIT: records left in $R, not committed"; return; }
  (cd /work/main || exit
  cp -f $R/stage2_kitti_geometry.json docs/runs/stage2_kitti_geometry.json 2>/dev/null
  cp -f $R/warm/warm_teacher.json docs/runs/stage2_kitti_geometry_teacher.json 2>/dev/null
  # the marked tables of README/docs read the record: rewrite them in the same commit
  python -m tools.dev.fill_experiment_tables > /dev/null 2>&1
  for i in 1 2 3 4 5; do
    git commit -q -m "stage2_kitti_geometry records after: $1 (AMD EPYC Zen 5, avx512f avx512_bf16, driver15), the tables they write" -- docs/runs/stage2_kitti_geometry.json docs/runs/stage2_kitti_geometry_teacher.json README.md docs && break
    sleep 7
  done)
}
for name in "$@"; do
  echo "=== $(date -u +%FT%TZ) start $name"
  cd /work/wt41
  case $name in
    control_s0) $S2 --teacher L_p=$T --variants "" --seeds 0 --steps 300 --control ;;
    fills) python -m tools.stage2_references --world $R/warm/world --teacher L_p=$T --out $R/stage2 --eval-size 64x256 ;;
    v3_s0) $S2 --teacher L_p=$T --variants v3 --seeds 0 --steps 300 ;;
    v2_s0) $S2 --teacher L_p=$T --variants v2 --seeds 0 --steps 300 ;;
    v4_s0) $S2 --teacher L_p=$T --variants v4 --seeds 0 --steps 300 ;;
    oracle_lr) $S2 --oracle-init $T --variants v3 --seeds 0 --steps 300 --set train.learning_rate=3e-4 --lever lr3e-4 ;;
    oracle1200) $S2 --oracle-init $T --variants v3 --seeds 0 --steps 1200 ;;
    v3v2_s1) $S2 --teacher L_p=$T --variants v3,v2 --seeds 1 --steps 300 ;;
    v3v2_s2) $S2 --teacher L_p=$T --variants v3,v2 --seeds 2 --steps 300 ;;
    control_s12) $S2 --teacher L_p=$T --variants "" --seeds 1,2 --steps 300 --control ;;
    oracle4800) $S2 --oracle-init $T --variants v3 --seeds 0 --steps 4800 ;;
    control1200) $S2 --teacher L_p=$T --variants "" --seeds 0 --steps 1200 --control ;;
    control4800) $S2 --teacher L_p=$T --variants "" --seeds 0 --steps 4800 --control ;;
    v3_4800) $S2 --teacher L_p=$T --variants v3 --seeds 0 --steps 4800 ;;
    oracle1200_photo) $S2 --oracle-init $T --variants v3 --seeds 0 --steps 1200 --set self_supervision.weight_photometric=1.0 --lever photometric ;;
    v2_4800) $S2 --teacher L_p=$T --variants v2 --seeds 0 --steps 4800 ;;
    v3_4800_s1) $S2 --teacher L_p=$T --variants v3 --seeds 1 --steps 4800 ;;
    t4800_control1200) $S2 --teacher L_p4800=$R/stage2/L_p_control_seed0_4800steps --variants "" --seeds 0 --steps 1200 --control ;;
    t4800_v3_1200) $S2 --teacher L_p4800=$R/stage2/L_p_control_seed0_4800steps --variants v3 --seeds 0 --steps 1200 ;;
    t4800_v3_4800) $S2 --teacher L_p4800=$R/stage2/L_p_control_seed0_4800steps --variants v3 --seeds 0 --steps 4800 ;;
    t4800_control4800) $S2 --teacher L_p4800=$R/stage2/L_p_control_seed0_4800steps --variants "" --seeds 0 --steps 4800 --control ;;
    oracle1200_patch64) $S2 --oracle-init $T --variants v3 --seeds 0 --steps 1200 --set self_supervision.patch_height=64 --lever patch64x136 ;;
    t4800_v3_1200_patch64) $S2 --teacher L_p4800=$R/stage2/L_p_control_seed0_4800steps --variants v3 --seeds 0 --steps 1200 --set self_supervision.patch_height=64 --lever patch64x136 ;;
    *) echo "unknown step $name"; exit 2 ;;
  esac
  echo "=== $(date -u +%FT%TZ) end $name rc=$?"
  commit "$name"
done
