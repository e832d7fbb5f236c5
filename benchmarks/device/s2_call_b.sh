#!/usr/bin/env bash
# Session 2, device call B: planner benchmarks (latency, floor, throughput, FLOPs, peak) and the
# evaluation of the model from call A on 100 problems of each v1 test set (spread, K = 500, T = 256).
# Uses call A's outputs in .devcache/ when the machine is still warm, else the carried tree.
source benchmarks/device/common.sh
ROOT=$PWD; C=$ROOT/.devcache; mkdir -p $C
export PYTHONPATH=$ROOT/.devcarry/src:/tmp/site
cd .devcarry/src
MODEL=$C/models/full; [ -f $MODEL/config.json ] || MODEL=$ROOT/socdiff_jax/assets/default_model
TS=$C/v1; [ -f $TS/global.h5 ] || TS=$ROOT/data/testsets/v1; [ -f $TS/global.h5 ] || TS=$ROOT/data/testsets/pilot
echo "model $MODEL sets $TS"; echo "$MODEL $TS" > $W/logs/inputs.txt
if [ ! -f $TS/global.h5 ] && [ -d $C/v1/runs ]; then  # call A's test-set build did not finish: resume it
  ( JAX_PLATFORMS=cpu OMP_NUM_THREADS=1 taskset -c 4-15 timeout ${TS_S:-300} python3 -m socdiff_jax data testsets \
      --out $C/v1 --size 1800 --workers 12 --attempt-factor 1.6 > $W/logs/testsets.log 2>&1 ) &
fi
taskset -c 0-3 timeout ${BENCH_S:-260} python3 benchmarks/bench_plan.py --set $TS/global.h5 --model $MODEL \
  --out $W/bench/plan_h100.json --sections latency,floor,throughput,flops,peak --buckets 0,8 --n-latency 4 \
  --repeats 2 --P 16 --n-throughput 32 2>&1 | grep '^{\|Error' | cut -c1-400
echo "bench done at $(elapsed) s"; pack
taskset -c 0-3 timeout ${EVAL_S:-270} python3 benchmarks/device/eval_sets.py $MODEL $TS $W/eval_main ${N:-100} 16 \
  $(( ${EVAL_S:-270} - 10 )) dynamic 2>&1 | grep '^{\|limit\|Error' | cut -c1-500
echo "eval done at $(elapsed) s"; pack
wait
for s in global both hybrid; do [ -f $C/v1/$s.h5 ] && cp $C/v1/$s.h5 $W/; done; cp $C/v1/*.json $W/ 2>/dev/null
pack; echo "total $(elapsed) s"
