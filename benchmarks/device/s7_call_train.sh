#!/usr/bin/env bash
# Device call "train on the pool" (#6, #8, #9): the full recipe (Adam lr 1e-3, bf16 compute, 2,500 steps at
# batch 16,384) on the whole verified pool (.devdata/pool_s7.npz: 118,061 trajectories, POOL=... for another; the compact archive of
# socdiff_jax.data.archive, 18 MB), exported as bf16 and returned ($OUT/model_pool.tgz); then, as time allows,
# the new model on the first chunks of the interleaved v1 sets (the same problems, in the same order, as the
# shipped model's eval_h200_s5_20261213 folder: a paired comparison, one point of the data-size curve at
# 105,912 against the shipped model's 12,367). Starts the background data generator (its seed in logs/datagen_seed.txt).
# Carry (the pool and the wheels together exceed 64 MiB with the 25.7 MiB tree):
#   call 1, train:  .devcarry/src .devcarry/franka_panda .devcarry/COMMIT .devdata/pool_s7.npz   (about 50 MB)
#   call 2 on the warm machine, evaluate (SKIP_TRAIN=1): .whl_core .devcarry/src .devcarry/franka_panda .devcarry/COMMIT
# Without wheels the call trains only (no MuJoCo for the final check, no OMPL for the data generator).
[ -d /tmp/site/trimesh ] && SKIP_INSTALL=1
ls .whl_core/*.whl > /dev/null 2>&1 || { SKIP_INSTALL=1; NO_WHEELS=1; }
source benchmarks/device/common.sh
if [ -z "${NO_WHEELS:-}" ] || [ -d /tmp/site/trimesh ]; then source benchmarks/device/start_datagen.sh
else ROOT=$PWD; export PYTHONPATH=$ROOT/.devcarry/src; cd .devcarry/src; TS=$ROOT/data/testsets/v1; fi
if [ -z "${SKIP_TRAIN:-}" ]; then
  python3 benchmarks/device/prep_data.py /tmp/train.npy $ROOT/.devdata/${POOL:-pool_s7.npz} 2>&1 | tail -1
  taskset -c 0-3 python3 -m socdiff_jax train --data /tmp/train.npy --out /tmp/run_pool --optimizer adam --lr 0.001 \
    --dtype bfloat16 --time-limit ${TRAIN_S:-330} --quiet > "$W/logs/train_pool.log" 2>&1
  tail -4 "$W/logs/train_pool.log"; mkdir -p "$W/run_pool"
  cp /tmp/run_pool/metrics.jsonl /tmp/run_pool/config.json /tmp/run_pool/summary.json "$W/run_pool/" 2>/dev/null
  python3 benchmarks/device/export_bf16.py /tmp/run_pool/model /tmp/ship_pool > /dev/null && tar czf "$OUT/model_pool.tgz" -C /tmp ship_pool
  echo "train done at $(elapsed) s"; pack > /dev/null
fi
BUDGET=${BUDGET:-560}; LEFT=$(( BUDGET - 45 - $(elapsed) )); echo "eval with $LEFT s"
[ $LEFT -gt 60 ] && [ -d /tmp/ship_pool ] && [ -d /tmp/site/mujoco ] && SOCDIFF_SETS=${SETS:-global,hybrid,both} SOCDIFF_SET_S=${SET_S:-inf} \
  SOCDIFF_SET_S_LIST=${SET_S_LIST:-} SOCDIFF_KERNEL=${KER:-pallas} SOCDIFF_BUCKET=16 SOCDIFF_ORDER_BUCKET=16 SOCDIFF_INTERLEAVE=1 \
  taskset -c 0-3 timeout $(( LEFT + 15 )) python3 benchmarks/device/eval_sets.py /tmp/ship_pool $TS $W/eval_pool 1800 1 $LEFT dynamic \
  2>&1 | grep '^{\|limit\|Error' | cut -c1-700
echo "eval done at $(elapsed) s"; pack > /dev/null
[ -d /tmp/site/mujoco ] && { HARVEST_NAME=trajectories_s7.npz; source benchmarks/device/harvest_data.sh; }
pack; echo "total $(elapsed) s"
