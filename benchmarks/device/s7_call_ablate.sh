#!/usr/bin/env bash
# Device call "ablations" (#9: Tables 2 and 3, Table 1's guided baselines): each variant on the first problems of
# the interleaved v1 Both set (the paper's Table 2 is on Both), SET_S seconds each (its compile included), with the
# pool-trained model when this warm machine holds it (/tmp/ship_pool from s7_call_a.sh), else the shipped one.
# The dynamic reference on the same problems, same key and order, is the eval folder of the same model.
# Carry: .whl_core .devcarry/src .devcarry/franka_panda .devcarry/COMMIT
# Env: VARIANTS (default Table 2's fixed starts and Table 3's x_t), SET_S (default 85), BUDGET (default 560).
[ -d /tmp/site/trimesh ] && SKIP_INSTALL=1
source benchmarks/device/common.sh
source benchmarks/device/start_datagen.sh
# Always /tmp/ship_pool (a copy of the shipped model, which is the pool model since session 7, when missing), so
# run.json names the same model_dir as the dynamic reference folder eval_h100_s7_pool_20261214 (paper_tables.py
# pairs a variant with dynamic on the same problems only when the two name one model).
M=/tmp/ship_pool; [ -d $M ] || { mkdir -p $M; cp "$MODEL/config.json" "$MODEL/params.npz" $M/; }
echo "model $M"
BUDGET=${BUDGET:-560}; LEFT=$(( BUDGET - 40 - $(elapsed) ))
# OBSTACLE_BUCKET (default 16): 48 packs every v2 scene (at most 48 boxes) into one program per variant (one compile of
# about 45 s instead of three, for buckets 16 / 32 / 48), at about 3x the cost work on the smaller scenes: the better
# trade for a variant's first slice of about 100 s. A folder resumes only with the bucket it was started with.
SOCDIFF_SETS=${SETS:-both} SOCDIFF_SET_S=${SET_S:-85} SOCDIFF_KERNEL=pallas SOCDIFF_BUCKET=${OBSTACLE_BUCKET:-16} SOCDIFF_ORDER_BUCKET=16 \
  SOCDIFF_INTERLEAVE=1 taskset -c 0-3 timeout $(( LEFT + 15 )) python3 benchmarks/device/eval_sets.py $M $TS \
  $W/ablate 1800 1 $LEFT ${VARIANTS:-fixed:32 fixed:64 fixed:128 fixed:256 xt} 2>&1 | grep '^{\|limit\|Error' | cut -c1-600
echo "ablate done at $(elapsed) s"; pack > /dev/null
HARVEST_NAME=trajectories_s7_ablate.npz; source benchmarks/device/harvest_data.sh
pack; echo "total $(elapsed) s"
