#!/usr/bin/env bash
# Device call A of session 8 (#10, #9): the profiler trace of one guided step's parts (profile_parts.py: the costs'
# value + gradient and value with the Pallas kernel, the U-Net forward in the chain's form; about 90 s), then THEN
# (default the ablations, s7_call_ablate.sh: VARIANTS, SET_S each, on the interleaved Both set with the shipped
# model; or s5_call_b.sh: the dynamic evaluation, SETS / SET_S) in what is left of BUDGET. TS_VERSION picks the sets. Carry: .whl_core .devcarry/src .devcarry/franka_panda .devcarry/COMMIT
[ -d /tmp/site/trimesh ] && SKIP_INSTALL=1
source benchmarks/device/common.sh
source benchmarks/device/start_datagen.sh
mkdir -p $W/bench/profile
taskset -c 0-3 timeout ${PROF_S:-110} python3 benchmarks/profile_parts.py --set $TS/global.h5 --model $MODEL \
  --kernel pallas --parts costs_vg,costs_value,unet_table --out $W/bench/profile/profile_s8_pallas.json --tag s8_pallas 2>&1 \
  | grep '^{\|Error' | cut -c1-900
echo "profile done at $(elapsed) s"; pack > /dev/null
cd $ROOT
export BUDGET=$(( ${BUDGET:-570} - $(elapsed) )) SKIP_INSTALL=1
bash ${THEN:-benchmarks/device/s7_call_ablate.sh}
