#!/usr/bin/env bash
# Session 5, device call D (#10): batch throughput on the same 32 global problems at P = 16 (chunks sorted by
# bucket, session 5's batched IK) and at P = 1, one process, the Pallas kernel; then XLA command buffers for the
# loop bodies against the default on one-plan latency (same run). Harvests the data generator.
# Carry on a warm machine: .devcarry/src .devcarry/franka_panda .devcarry/COMMIT (add .whl_core on a fresh one)
[ -d /tmp/site/trimesh ] && SKIP_INSTALL=1
source benchmarks/device/common.sh
source benchmarks/device/start_datagen.sh
KER=${KER:-pallas}
taskset -c 0-3 timeout ${TP_S:-260} python3 benchmarks/bench_plan.py --set $TS/global.h5 --model $MODEL \
  --out $W/bench/plan_tp_s5_$KER.json --sections throughput --P ${TP_P:-16,1} --n-throughput 32 --order-bucket 16 \
  --buckets 16 --kernel $KER --tag s5_tp_$KER 2>&1 | grep '^{\|Error' | cut -c1-400
echo "throughput done at $(elapsed) s"; pack > /dev/null
CB=--xla_gpu_enable_command_buffer=FUSION,CUBLAS,CUBLASLT,CUSTOM_CALL,CUDNN,WHILE,CONDITIONAL
for v in base cmdbuf; do
  [ $(elapsed) -gt ${CB_AFTER:-420} ] && { echo "no time for $v"; continue; }
  F=""; [ $v = cmdbuf ] && F=$CB
  XLA_FLAGS="$F" taskset -c 0-3 timeout 80 python3 benchmarks/bench_plan.py --set $TS/global.h5 --model $MODEL \
    --out $W/bench/plan_s5_$v.json --sections latency --buckets 16 --n-latency 2 --repeats 2 --kernel $KER \
    --tag s5_$v 2>&1 | grep '^{\|Error' | cut -c1-300
done
echo "command buffers done at $(elapsed) s"; pack > /dev/null
HARVEST_NAME=trajectories_s5_f16.npz; source benchmarks/device/harvest_data.sh
pack; echo "total $(elapsed) s"
