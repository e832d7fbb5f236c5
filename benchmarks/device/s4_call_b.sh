#!/usr/bin/env bash
# Session 4, device call B2 (#8, #6): the shipped model on 100 problems spread over v1 global and hybrid
# (P = 1, K = 500, Pallas kernel, obstacle bucket 16 so each set compiles once, persistent compile
# cache so the second set reuses the first's programs); the 12 free cores generate expert data
# (trimesh now carried) and are harvested at the end.
# Carry: .whl_core .devcarry/src .devcarry/franka_panda .devcarry/COMMIT
[ -d /tmp/site/trimesh ] && SKIP_INSTALL=1
source benchmarks/device/common.sh
source benchmarks/device/start_datagen.sh
BUDGET=${BUDGET:-330}; LEFT=$(( BUDGET - 40 - $(elapsed) )); echo "eval with $LEFT s"
SOCDIFF_SETS=${SETS:-global,hybrid} SOCDIFF_SET_S=$(( LEFT / 2 + 10 )) SOCDIFF_KERNEL=pallas SOCDIFF_BUCKET=16 \
  taskset -c 0-3 timeout $(( LEFT + 10 )) python3 \
  benchmarks/device/eval_sets.py $MODEL $TS $W/eval_s4 100 1 $LEFT dynamic 2>&1 | grep '^{\|limit\|Error' | cut -c1-600
echo "eval done at $(elapsed) s"; pack > /dev/null
source benchmarks/device/harvest_data.sh
pack; echo "total $(elapsed) s"
