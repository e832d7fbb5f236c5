#!/usr/bin/env bash
# Device call 3 (right after call 2, on the warm machine): evaluate the shipped candidate on the
# test sets (one process, one compile), single-problem latency, and the MJX check benchmark.
set -u
if [ ! -d /tmp/site/mujoco ]; then source benchmarks/device/common.sh; else
  T_START=$(date +%s); export PYTHONPATH=$PWD:/tmp/site SOCDIFF_PANDA_DIR=$PWD/.devcarry/franka_panda PYTHONUNBUFFERED=1
  export SOCDIFF_COMMIT=$(cat .devcarry/COMMIT); W=/tmp/o3; mkdir -p $W/logs $W/bench
  elapsed() { echo $(( $(date +%s) - T_START )); }; fi
W=/tmp/o3; mkdir -p $W/logs $W/bench
export PYTHONPATH=$PWD/.devcarry/src:/tmp/site
cd .devcarry/src
[ -d /tmp/ship_adam ] || tar xzf ../models/model_adam.tgz -C /tmp
[ -d /tmp/ts ] || tar xzf ../models/testsets.tgz -C /tmp
MODEL=${MODEL:-/tmp/ship_adam}
timeout ${EVAL_S:-300} python3 benchmarks/device/eval_sets.py $MODEL /tmp/ts /tmp/eval ${N:-100} ${CHUNK:-10} ${EVAL_S:-300} dynamic 2>&1 | grep '^{\|limit\|Error' | cut -c1-600
echo "eval done at $(elapsed) s"
timeout 100 python3 benchmarks/bench_check.py --mjx --out "$W/bench" > "$W/logs/bench_check.log" 2>&1; tail -3 "$W/logs/bench_check.log"
cp -r /tmp/eval "$W/"
tar czf "$OUT/results3.tgz" -C "$W" .; ls -la $OUT; echo "total $(elapsed) s"
