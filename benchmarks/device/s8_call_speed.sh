#!/usr/bin/env bash
# Device call "speed" (#10, session 8): (1) a profiler trace of one guided step's parts at K = 500, bucket 16
# (the costs' value + gradient with the Pallas kernel and with XLA's path, the value alone, the U-Net forward in
# the chain's form), summed kernel by kernel (benchmarks/profile_parts.py); (2) one-plan latency with the U-Net's
# time table on and off (NOTES row 12; bench_plan --time-table 1,0, 2 problems x 2 warm plans).
# Carry: .whl_lite .devcarry/src .devcarry/franka_panda .devcarry/COMMIT
[ -d /tmp/site/trimesh ] && SKIP_INSTALL=1
source benchmarks/device/common.sh
source benchmarks/device/start_datagen.sh
source $ROOT/benchmarks/device/profile_step.sh
PROFILE_KERNEL=xla PROFILE_PARTS=costs_vg PROF_S=60 source $ROOT/benchmarks/device/profile_step.sh
taskset -c 0-3 timeout ${PLAN_S:-200} python3 benchmarks/bench_plan.py --set $TS/global.h5 --model $MODEL \
  --out $W/bench/plan_s8_timetable.json --sections latency --buckets 16 --n-latency 2 --repeats 2 --kernel pallas \
  --time-table 1,0 --tag s8_timetable 2>&1 | grep '^{\|Error' | cut -c1-300
echo "plan done at $(elapsed) s"; pack > /dev/null
HARVEST_NAME=trajectories_s8_speed.npz; source benchmarks/device/harvest_data.sh
pack; echo "total $(elapsed) s"
