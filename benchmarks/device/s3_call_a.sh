#!/usr/bin/env bash
# Session 3, device call A (#10, #12): the fused Pallas cost kernel against XLA's path (costs alone at
# K = 500 and 8,000, then the whole planner: latency, floor, throughput), and whether guided plans are
# now bit-identical (the FK gather's scatter-add is gone). The 12 free CPU cores generate expert data
# in a detached session that outlives this call while the machine stays warm (harvested later).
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
TS=$ROOT/data/testsets/v1
taskset -c 0-3 timeout 150 python3 benchmarks/bench_costs.py --K 500,8000 --B 16,32 --kernels xla,pallas \
  --out $W/bench/costs_gpu.json > $W/logs/bench_costs.log 2>&1; tail -c 1500 $W/logs/bench_costs.log; echo
echo "costs done at $(elapsed) s"; pack > /dev/null
KER=pallas; python3 -c "import json,sys; r=json.load(open('$W/bench/costs_gpu.json'))['results']; \
sys.exit(0 if 'median_s' in r.get('value_and_grad_paper/pallas/K500/B16', {}) else 1)" || KER=xla; echo $KER > /tmp/kernel_choice
for spec in "$KER latency,floor" "xla latency"; do set -- $spec
  taskset -c 0-3 timeout 170 python3 benchmarks/bench_plan.py --set $TS/global.h5 --out $W/bench/plan_$1.json \
    --sections $2 --buckets 8 --n-latency 4 --repeats 2 --kernel $1 --tag s3_$1 2>&1 | grep '^{\|Error' | cut -c1-300
  echo "plan $1 done at $(elapsed) s"; pack > /dev/null
done
LEFT=$(( 560 - $(elapsed) ))
[ $LEFT -gt 60 ] && taskset -c 0-3 timeout $LEFT python3 benchmarks/bench_plan.py --set $TS/global.h5 \
  --out $W/bench/plan_tp_$KER.json --sections throughput --P 16,4 --n-throughput 32 --order-bucket 8 --kernel $KER \
  --tag s3_tp_$KER 2>&1 | grep '^{\|Error' | cut -c1-300
source benchmarks/device/harvest_data.sh
pack; echo "total $(elapsed) s"
