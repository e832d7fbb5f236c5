#!/usr/bin/env bash
# Session 3, device call B (#4, #10, #9): MJX 500 x 50, simplified hulls first (#4); batch throughput
# with the kernel call A chose (P = 16 and 4, problems sorted by bucket); then the paper's ablations and
# baselines on 50 problems spread over `both` as far as time allows; XLA command buffers vs default. Harvests the data generator.
# Carry: .whl_core .whl_mjx .devcarry/src .devcarry/franka_panda .devcarry/COMMIT
[ -d /tmp/site/mujoco ] && SKIP_INSTALL=1
source benchmarks/device/common.sh
[ -d /tmp/site/mujoco_mjx ] || python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir \
  --upgrade --target /tmp/site .whl_mjx/*.whl || echo "mjx wheels failed"
W=/tmp/o_b; mkdir -p $W/logs $W/bench
ROOT=$PWD; export PYTHONPATH=$ROOT/.devcarry/src:/tmp/site
cd .devcarry/src
TS=$ROOT/data/testsets/v1; MODEL=$ROOT/socdiff_jax/assets/default_model
KER=$(cat /tmp/kernel_choice 2>/dev/null || echo pallas); echo "kernel $KER" | tee $W/logs/choice.txt
taskset -c 0-3 timeout ${MJX_S:-300} python3 benchmarks/bench_check.py --mjx-only --out $W/bench > $W/logs/mjx.log 2>&1
tail -c 1500 $W/logs/mjx.log; echo; echo "mjx done at $(elapsed) s"; pack > /dev/null
taskset -c 0-3 timeout ${TP_S:-130} python3 benchmarks/bench_plan.py --set $TS/global.h5 --model $MODEL \
  --out $W/bench/plan_tp_$KER.json --sections throughput --P 16,4 --n-throughput 32 --order-bucket 8 --kernel $KER \
  --tag s3_tp_$KER 2>&1 | grep '^{\|Error' | cut -c1-300
echo "throughput done at $(elapsed) s"; pack > /dev/null
CB=--xla_gpu_enable_command_buffer=FUSION,CUBLAS,CUBLASLT,CUSTOM_CALL,CUDNN,WHILE,CONDITIONAL
for v in base cmdbuf; do  # XLA command buffers (CUDA graphs) for the loop bodies, against the default, same run
  F=""; [ $v = cmdbuf ] && F=$CB
  XLA_FLAGS="$F" taskset -c 0-3 timeout 70 python3 benchmarks/bench_plan.py --set $TS/global.h5 --model $MODEL --out $W/bench/plan_$v.json \
    --sections latency --buckets 8 --n-latency 2 --repeats 2 --kernel $KER --tag s3_$v 2>&1 | grep '^{\|Error' | cut -c1-300
done
echo "command buffers done at $(elapsed) s"; pack > /dev/null
LEFT=$(( 550 - $(elapsed) ))
[ $LEFT -gt 40 ] && SOCDIFF_SETS=both SOCDIFF_KERNEL=$KER SOCDIFF_BUCKET=8 taskset -c 0-3 timeout $(( LEFT + 10 )) \
  python3 benchmarks/device/eval_sets.py $MODEL $TS $W/eval_ablation 50 1 $LEFT off xt ensemble fixed:64 xt:64 \
  2>&1 | grep '^{\|limit\|Error' | cut -c1-400
source benchmarks/device/harvest_data.sh
pack; echo "total $(elapsed) s"
