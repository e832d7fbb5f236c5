#!/usr/bin/env bash
# Device call "speed" (#10): session 6's three changes to the chain's step, each against what it replaced, on one
# machine: (1) the FK's and AABBs' 4x4 products as multiply-adds and (2) the AABBs' closed-form gradient
# (bench_chain_parts --mm dot --aabb-grad autodiff = the code before; costs only, both kernels); (3) the U-Net's
# time projections precomputed before the loop (bench_chain_parts unet rows unet_fori vs unet_fori_table, and
# bench_plan latency --time-table 1,0 on 2 problems x 2 warm plans). NOTES rows 10-12.
# Carry: .whl_core .devcarry/src .devcarry/franka_panda .devcarry/COMMIT
[ -d /tmp/site/trimesh ] && SKIP_INSTALL=1
source benchmarks/device/common.sh
source benchmarks/device/start_datagen.sh
for v in ${VARIANTS:-dot:autodiff small:autodiff small:closed}; do
  m=${v%%:*}; g=${v##*:}
  taskset -c 0-3 timeout ${PART_S:-80} python3 benchmarks/bench_chain_parts.py --set $TS/global.h5 --model $MODEL \
    --sections costs --mm $m --aabb-grad $g --out $W/bench/parts_s7_${m}_$g.json --tag s7_${m}_$g --repeats 3 2>&1 \
    | grep '^{\|Error' | cut -c1-500
  echo "parts $v done at $(elapsed) s"; pack > /dev/null
done
taskset -c 0-3 timeout ${UNET_S:-90} python3 benchmarks/bench_chain_parts.py --set $TS/global.h5 --model $MODEL \
  --sections unet --out $W/bench/parts_s7_unet.json --tag s7_unet --repeats 3 2>&1 | grep '^{\|Error' | cut -c1-600
echo "unet done at $(elapsed) s"; pack > /dev/null
taskset -c 0-3 timeout ${PLAN_S:-200} python3 benchmarks/bench_plan.py --set $TS/global.h5 --model $MODEL \
  --out $W/bench/plan_s7.json --sections latency --buckets 16 --n-latency 2 --repeats 2 --kernel pallas \
  --time-table 1,0 --tag s7 2>&1 | grep '^{\|Error' | cut -c1-300
echo "plan done at $(elapsed) s"; pack > /dev/null
HARVEST_NAME=trajectories_s7_speed.npz; source benchmarks/device/harvest_data.sh
pack; echo "total $(elapsed) s"
