#!/usr/bin/env bash
# Session 3, device call A (#10, #12, #8): the fused Pallas cost kernel against XLA's path (costs alone
# at K = 500 and 8,000; then one plan: latency, and whether warm plans are bit-identical now that the
# FK gather's scatter-add is gone); the unguided floor; then the shipped model on 100 problems spread
# over each v1 test set with the faster kernel. The 12 free CPU cores generate expert data in a
# detached session that outlives this call while the machine stays warm (harvested at every call's end).
# Carry: .whl_core .devcarry
[ -d /tmp/site/mujoco ] && SKIP_INSTALL=1
source benchmarks/device/common.sh
ROOT=$PWD; export PYTHONPATH=$ROOT/.devcarry/src:/tmp/site
mkdir -p /tmp/models && cp -r $ROOT/.devcarry/models/* /tmp/models/ 2>/dev/null
cd .devcarry/src
if ! pgrep -f "data generate" > /dev/null; then
  setsid bash -c "JAX_PLATFORMS=cpu OMP_NUM_THREADS=1 taskset -c 4-15 timeout 1700 python3 -m socdiff_jax data generate \
    --n 400000 --workers 12 --per-scene 16 --shard-size 32 --out /tmp/data --seed 606 --no-merge > /tmp/datagen.log 2>&1" \
    < /dev/null > /dev/null 2>&1 &
fi
TS=$ROOT/data/testsets/v1; MODEL=$ROOT/socdiff_jax/assets/default_model
taskset -c 0-3 timeout 100 python3 benchmarks/bench_costs.py --K 500,8000 --B 16 --kernels xla,pallas --repeats 5 \
  --out $W/bench/costs_gpu.json > $W/logs/bench_costs.log 2>&1; tail -c 1500 $W/logs/bench_costs.log; echo
echo "costs done at $(elapsed) s"; pack > /dev/null
KER=pallas; python3 -c "import json,sys; r=json.load(open('$W/bench/costs_gpu.json'))['results']; \
sys.exit(0 if 'median_s' in r.get('value_and_grad_paper/pallas/K500/B16', {}) else 1)" || KER=xla; echo $KER > /tmp/kernel_choice
BUDGET=${BUDGET:-565}  # seconds this call may use in all (the device time left may be less than 600)
taskset -c 0-3 timeout 120 python3 benchmarks/bench_plan.py --set $TS/global.h5 --model $MODEL --out $W/bench/plan_$KER.json \
  --sections ${LAT_SECTIONS:-latency,floor} --buckets 8 --n-latency ${N_LAT:-2} --repeats 2 --kernel $KER --tag s3_$KER \
  2>&1 | grep '^{\|Error' | cut -c1-300
echo "plan $KER done at $(elapsed) s"; pack > /dev/null
LEFT=$(( BUDGET - 75 - $(elapsed) )); echo "eval with $LEFT s"
[ $LEFT -gt 40 ] && SOCDIFF_SETS=global,hybrid,both SOCDIFF_SET_S=$(( LEFT / 3 + 25 )) SOCDIFF_KERNEL=$KER SOCDIFF_BUCKET=8 \
  taskset -c 0-3 timeout $(( LEFT + 10 )) python3 \
  benchmarks/device/eval_sets.py $MODEL $TS $W/eval_main 100 1 $LEFT dynamic 2>&1 | grep '^{\|limit\|Error' | cut -c1-500
echo "eval done at $(elapsed) s"; pack > /dev/null
LEFT=$(( BUDGET - 25 - $(elapsed) ))
[ "$KER" != xla ] && [ $LEFT -gt 30 ] && taskset -c 0-3 timeout $LEFT python3 benchmarks/bench_plan.py --set $TS/global.h5 --model $MODEL \
  --out $W/bench/plan_xla.json --sections latency --buckets 8 --n-latency 1 --repeats 2 --kernel xla --tag s3_xla 2>&1 \
  | grep '^{\|Error' | cut -c1-300
source benchmarks/device/harvest_data.sh
pack; echo "total $(elapsed) s"
