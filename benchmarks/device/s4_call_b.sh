#!/usr/bin/env bash
# Session 4, device call B2 (#8, #6): the shipped model on 100 problems spread over v1 global and hybrid
# (P = 1, K = 500, Pallas kernel, obstacle bucket 16 so each set compiles once, persistent compile
# cache so the second set reuses the first's programs); the 12 free cores generate expert data
# (trimesh now carried) and are harvested at the end.
# Carry: .whl_core .devcarry/src .devcarry/franka_panda .devcarry/COMMIT
[ -d /tmp/site/trimesh ] && SKIP_INSTALL=1
source benchmarks/device/common.sh
ROOT=$PWD; export PYTHONPATH=$ROOT/.devcarry/src:/tmp/site
cd .devcarry/src
if ! pgrep -f "data generate" > /dev/null; then
  rm -rf /tmp/data
  setsid bash -c "JAX_PLATFORMS=cpu OMP_NUM_THREADS=1 SOCDIFF_PANDA_DIR=$SOCDIFF_PANDA_DIR taskset -c 4-15 timeout 1700 python3 -m socdiff_jax data generate \
    --n 400000 --workers 12 --per-scene 16 --shard-size 32 --out /tmp/data --seed 606 --no-merge > /tmp/datagen.log 2>&1" \
    < /dev/null > /dev/null 2>&1 &
fi
TS=$ROOT/data/testsets/v1; MODEL=$ROOT/socdiff_jax/assets/default_model
export JAX_COMPILATION_CACHE_DIR=/tmp/jcc JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS=1
BUDGET=${BUDGET:-330}; LEFT=$(( BUDGET - 40 - $(elapsed) )); echo "eval with $LEFT s"
SOCDIFF_SETS=${SETS:-global,hybrid} SOCDIFF_SET_S=$(( LEFT / 2 + 10 )) SOCDIFF_KERNEL=pallas SOCDIFF_BUCKET=16 \
  taskset -c 0-3 timeout $(( LEFT + 10 )) python3 \
  benchmarks/device/eval_sets.py $MODEL $TS $W/eval_s4 100 1 $LEFT dynamic 2>&1 | grep '^{\|limit\|Error' | cut -c1-600
echo "eval done at $(elapsed) s"; pack > /dev/null
source benchmarks/device/harvest_data.sh
pack; echo "total $(elapsed) s"
