#!/usr/bin/env bash
# Session 6, device call A (#10): where the chain's time goes, with and without XLA command buffers.
# 1. bench_chain_parts.py (U-Net forward: called per step / static fori_loop / traced while_loop / bf16;
#    costs value and value+gradient, both kernels) once per flag set;
# 2. bench_plan.py latency (2 problems x 2 warm plans, bucket 16, pallas) once per flag set.
# Starts the background data generator (seed 707, planned hybrid expert).
# Carry: .whl_core .devcarry/src .devcarry/franka_panda .devcarry/COMMIT
[ -d /tmp/site/trimesh ] && SKIP_INSTALL=1
source benchmarks/device/common.sh
source benchmarks/device/start_datagen.sh
CB=--xla_gpu_enable_command_buffer=FUSION,CUBLAS,CUBLASLT,CUSTOM_CALL,CUDNN,WHILE,CONDITIONAL
for v in ${VARIANTS:-base cmdbuf}; do
  F=""; [ $v = cmdbuf ] && F=$CB; [ $v = cmdbuf1 ] && F="$CB --xla_gpu_graph_min_graph_size=1"
  [ $(elapsed) -gt ${PARTS_AFTER:-200} ] && { echo "no time for parts $v"; continue; }
  XLA_FLAGS="$F" taskset -c 0-3 timeout 120 python3 benchmarks/bench_chain_parts.py --set $TS/global.h5 --model $MODEL \
    --out $W/bench/parts_s6_$v.json --tag s6_$v --repeats 3 2>&1 | grep '^{\|Error' | cut -c1-600
  echo "parts $v done at $(elapsed) s"; pack > /dev/null
done
for v in ${VARIANTS:-base cmdbuf}; do
  F=""; [ $v = cmdbuf ] && F=$CB; [ $v = cmdbuf1 ] && F="$CB --xla_gpu_graph_min_graph_size=1"
  [ $(elapsed) -gt ${PLAN_AFTER:-330} ] && { echo "no time for plan $v"; continue; }
  XLA_FLAGS="$F" taskset -c 0-3 timeout 170 python3 benchmarks/bench_plan.py --set $TS/global.h5 --model $MODEL \
    --out $W/bench/plan_s6_$v.json --sections latency --buckets 16 --n-latency 2 --repeats 2 --kernel pallas --steps-per-iteration ${SPI:-1,4} \
    --tag s6_$v 2>&1 | grep '^{\|Error' | cut -c1-300
  echo "plan $v done at $(elapsed) s"; pack > /dev/null
done
pack; echo "total $(elapsed) s"
