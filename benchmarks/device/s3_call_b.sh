#!/usr/bin/env bash
# Session 3, device call B (#8, #4): the shipped model on 100 problems spread over each v1 test set
# (K = 500, T = 256, dynamic start) with the cost kernel call A chose, in chunks of P problems
# (P from call A's throughput, 4 if unknown); then MJX 500 x 50, simplified hulls first (#4).
# Carry: .whl_core .whl_mjx .devcarry/src .devcarry/franka_panda .devcarry/COMMIT
[ -d /tmp/site/mujoco ] && SKIP_INSTALL=1
source benchmarks/device/common.sh
[ -d /tmp/site/mujoco_mjx ] || python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir \
  --upgrade --target /tmp/site .whl_mjx/*.whl || echo "mjx wheels failed"
W=/tmp/o_b; mkdir -p $W/logs $W/bench
ROOT=$PWD; export PYTHONPATH=$ROOT/.devcarry/src:/tmp/site
cd .devcarry/src
TS=$ROOT/data/testsets/v1; MODEL=$ROOT/socdiff_jax/assets/default_model
KER=$(cat /tmp/kernel_choice 2>/dev/null || echo xla)
P=$(python3 - <<'PY' 2>/dev/null || echo 4
import json
r = json.load(open("/tmp/o/bench/plan_tp_" + open("/tmp/kernel_choice").read().strip() + ".json"))
tp = {t["P"]: t["problems_per_s"] for t in r.get("throughput", [])}
lat = json.load(open("/tmp/o/bench/plan_" + open("/tmp/kernel_choice").read().strip() + ".json"))["latency"][0]["median_total_s"]
tp[1] = 1.0 / lat
print(max(tp, key=tp.get))
PY
)
echo "kernel $KER chunk $P" | tee $W/logs/choice.txt
SOCDIFF_KERNEL=$KER SOCDIFF_BUCKET=8 SOCDIFF_ORDER_BUCKET=8 taskset -c 0-3 timeout 330 python3 \
  benchmarks/device/eval_sets.py $MODEL $TS $W/eval_main 100 $P 320 dynamic 2>&1 | grep '^{\|limit\|Error' | cut -c1-500
echo "eval done at $(elapsed) s"; pack > /dev/null
LEFT=$(( 555 - $(elapsed) )); echo "mjx with $LEFT s"
[ $LEFT -gt 60 ] && taskset -c 0-3 timeout $LEFT python3 benchmarks/bench_check.py --mjx-only --out $W/bench > $W/logs/mjx.log 2>&1
tail -c 1200 $W/logs/mjx.log; echo
source benchmarks/device/harvest_data.sh
pack; echo "total $(elapsed) s"
