#!/usr/bin/env bash
# Session 5, device call A (#10, #8): does the Pallas kernel give XLA's J on the planner's own inputs now
# that the geometry's dots are full float32 (benchmarks/kernel_agreement.py, w = 0, both kernels in one
# process)? Then the shipped model on 100 problems spread over each v1 set with the kernel that passed
# (pallas if it agrees, else xla), every record keeping its U_t prefix for experiments/detector_replay.py.
# Resumable: on a warm machine a second call continues the same folders (SETS=..., BUDGET=...).
# Carry: .whl_core .devcarry/src .devcarry/franka_panda .devcarry/COMMIT
[ -d /tmp/site/trimesh ] && SKIP_INSTALL=1
source benchmarks/device/common.sh
source benchmarks/device/start_datagen.sh
BUDGET=${BUDGET:-560}
if [ ! -f /tmp/kernel_choice ]; then
  taskset -c 0-3 timeout ${AGREE_S:-240} python3 benchmarks/kernel_agreement.py --set $TS/global.h5 --model $MODEL \
    --n 2 --kernels xla,pallas --out $W/bench/kernel_agreement.json > $W/logs/agree.log 2>&1; tail -c 1500 $W/logs/agree.log
  python3 -c "import json,sys; sys.exit(0 if json.load(open('$W/bench/kernel_agreement.json'))['agree'] else 1)" \
    && echo pallas > /tmp/kernel_choice || echo xla > /tmp/kernel_choice
  echo "agreement done at $(elapsed) s"; pack > /dev/null
fi
KER=$(cat /tmp/kernel_choice); echo "kernel $KER"
LEFT=$(( BUDGET - 40 - $(elapsed) )); echo "eval with $LEFT s"
[ $LEFT -gt 60 ] && SOCDIFF_SETS=${SETS:-global,hybrid,both} SOCDIFF_KERNEL=$KER SOCDIFF_BUCKET=16 \
  taskset -c 0-3 timeout $(( LEFT + 10 )) python3 benchmarks/device/eval_sets.py $MODEL $TS $W/eval_s5 100 1 $LEFT dynamic \
  2>&1 | grep '^{\|limit\|Error' | cut -c1-600
echo "eval done at $(elapsed) s"; pack > /dev/null
HARVEST_NAME=trajectories_s5_f16.npz; source benchmarks/device/harvest_data.sh
pack; echo "total $(elapsed) s"
