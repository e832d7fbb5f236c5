#!/usr/bin/env bash
# Device call A of session 8 (#10, #9): the profiler trace of one guided step's parts (profile_parts.py: the costs'
# value + gradient and value with the Pallas kernel, the U-Net forward in the chain's form; about 90 s), then THEN
# (default the ablations, s7_call_ablate.sh: VARIANTS, SET_S each, on the interleaved Both set with the shipped
# model; or s5_call_b.sh: the dynamic evaluation, SETS / SET_S) in what is left of BUDGET. TS_VERSION picks the sets. TP=1 adds P = 16 / P = 1 throughput (about 200 s). Carry: .whl_lite .devcarry/src .devcarry/franka_panda .devcarry/COMMIT
[ -d /tmp/site/trimesh ] && SKIP_INSTALL=1
source benchmarks/device/common.sh
source benchmarks/device/start_datagen.sh
source $ROOT/benchmarks/device/profile_step.sh
# TP=1: batch throughput at P = 16 and P = 1 on the same 32 problems first (NOTES row 3 measured P = 16 slower, before
# the Pallas kernel and session 6's step changes; if it now wins, the evaluation should run at P = 16).
if [ -n "${TP:-}" ]; then
  taskset -c 0-3 timeout ${TP_S:-240} python3 benchmarks/bench_plan.py --set $TS/both.h5 --model $MODEL \
    --out $W/bench/plan_tp_s8.json --sections throughput --P ${TP_P:-16,1} --n-throughput 32 --order-bucket 16 \
    --buckets 16 --kernel pallas --tag s8_tp 2>&1 | grep '^{\|Error' | cut -c1-400
  echo "throughput done at $(elapsed) s"; pack > /dev/null
fi
cd $ROOT
export BUDGET=$(( ${BUDGET:-570} - $(elapsed) )) SKIP_INSTALL=1
bash ${THEN:-benchmarks/device/s7_call_ablate.sh}
