#!/usr/bin/env bash
# Device call A of session 8 (#10, #9): the profiler trace of one guided step's parts (profile_parts.py: the costs'
# value + gradient and value with the Pallas kernel, the U-Net forward in the chain's form; about 90 s), then THEN
# (default the ablations, s7_call_ablate.sh: VARIANTS, SET_S each, on the interleaved Both set with the shipped
# model; or s5_call_b.sh: the dynamic evaluation, SETS / SET_S) in what is left of BUDGET. TS_VERSION picks the sets. Carry: .whl_lite .devcarry/src .devcarry/franka_panda .devcarry/COMMIT
[ -d /tmp/site/trimesh ] && SKIP_INSTALL=1
source benchmarks/device/common.sh
source benchmarks/device/start_datagen.sh
source $ROOT/benchmarks/device/profile_step.sh
cd $ROOT
export BUDGET=$(( ${BUDGET:-570} - $(elapsed) )) SKIP_INSTALL=1
bash ${THEN:-benchmarks/device/s7_call_ablate.sh}
