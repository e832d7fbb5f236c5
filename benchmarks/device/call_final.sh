#!/usr/bin/env bash
# One device call: the full training recipe (Adam, bf16 compute, 2,500 steps at batch 16,384) on
# carried data while the CPU cores build the test sets and generate more data; then the
# evaluation of the trained model on the three test sets and a single-problem latency run.
# Outputs land in $OUT as soon as each stage ends (a call cut by its limit keeps them).
source benchmarks/device/common.sh
export PYTHONPATH=$PWD/.devcarry/src:/tmp/site
cd .devcarry/src
( JAX_PLATFORMS=cpu timeout ${TS_S:-210} python3 -m socdiff_jax data testsets --out /tmp/ts --size ${TS_SIZE:-150} \
    --workers 9 --time-limit 4 > "$W/logs/testsets.log" 2>&1; echo "testsets rc=$?" >> "$W/logs/testsets.log" ) &
TS=$!
( JAX_PLATFORMS=cpu timeout ${DATA_S:-400} python3 -m socdiff_jax data generate --n 400000 --workers 5 --per-scene 16 \
    --shard-size 32 --out /tmp/data --seed 303 --no-merge > "$W/logs/datagen.log" 2>&1; echo "datagen rc=$?" >> "$W/logs/datagen.log" ) &
python3 benchmarks/device/prep_data.py /tmp/train.npy ../data/*.npz 2>&1 | tail -1
python3 -m socdiff_jax train --data /tmp/train.npy --out /tmp/run_adam --optimizer adam --lr 0.001 --dtype bfloat16 \
    --time-limit ${TRAIN_S:-200} --quiet > "$W/logs/train_adam.log" 2>&1
tail -8 "$W/logs/train_adam.log"; mkdir -p "$W/run_adam"; cp /tmp/run_adam/metrics.jsonl /tmp/run_adam/config.json /tmp/run_adam/summary.json "$W/run_adam/"
python3 benchmarks/device/export_bf16.py /tmp/run_adam/model /tmp/ship_adam > /dev/null && tar czf "$OUT/model_adam.tgz" -C /tmp ship_adam
echo "train done at $(elapsed) s"
wait $TS; tail -c 300 "$W/logs/testsets.log"; echo
rm -rf /tmp/ts/runs/*/shards; tar czf "$OUT/testsets.tgz" -C /tmp ts
echo "testsets done at $(elapsed) s"
timeout ${EVAL_S:-190} python3 benchmarks/device/eval_sets.py /tmp/ship_adam /tmp/ts /tmp/eval ${N:-100} ${CHUNK:-10} $(( ${EVAL_S:-190} - 10 )) dynamic 2>&1 | grep '^{\|limit\|Error' | cut -c1-500
cp -r /tmp/eval "$W/"; tar czf "$OUT/results.tgz" -C "$W" .
echo "eval done at $(elapsed) s"
timeout ${SMOKE_S:-60} python3 benchmarks/device/plan_smoke.py /tmp/ship_adam "$W/plan_smoke.json" examples/*.json 2>&1 | grep '^{' | cut -c1-300
pkill -INT -f "data generate"; sleep 3
HARVEST_NAME=trajectories3_f16.npz; source benchmarks/device/harvest_data.sh
tar czf "$OUT/results.tgz" -C "$W" .; ls -la "$OUT"; echo "total $(elapsed) s"
