#!/usr/bin/env bash
# Device call A of session 7: train on the pool (s7_call_train.sh's first half: no wheels, the pool carried), then,
# on the same machine while the call's time lasts, s7_call_speed.sh's cost rows (session 6's FK multiply-adds and
# the AABBs' closed-form gradient against the code they replaced; JAX only, so no wheels are needed).
# Carry: .devcarry/src .devcarry/franka_panda .devcarry/COMMIT .devdata/pool_s7.npz (or POOL=pool_s6.npz with that file)
# Results: $OUT/model_pool.tgz and $OUT/results.tgz (run_pool/, logs/, bench/parts_s7_*.json).
LIMIT=${LIMIT:-560}
T0=$(date +%s)
bash benchmarks/device/s7_call_train.sh
SKIP_INSTALL=1 source benchmarks/device/common.sh > /dev/null
cd .devcarry/src; export PYTHONPATH=$PWD; MODEL=$OLDPWD/socdiff_jax/assets/default_model; TS=$OLDPWD/data/testsets/v1
for v in ${VARIANTS:-small:closed dot:autodiff small:autodiff}; do
  left=$(( LIMIT - ($(date +%s) - T0) - 10 )); [ $left -lt 40 ] && { echo "no time for $v ($left s)"; continue; }
  m=${v%%:*}; g=${v##*:}
  taskset -c 0-3 timeout $(( left < ${PART_S:-80} ? left : ${PART_S:-80} )) python3 benchmarks/bench_chain_parts.py \
    --set $TS/global.h5 --model $MODEL --sections costs --mm $m --aabb-grad $g --out $W/bench/parts_s7_${m}_$g.json \
    --tag s7_${m}_$g --repeats 3 2>&1 | grep '^{\|Error' | cut -c1-500
  echo "parts $v done at $(( $(date +%s) - T0 )) s"; pack > /dev/null
done
pack; echo "call total $(( $(date +%s) - T0 )) s"
