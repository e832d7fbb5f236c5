#!/usr/bin/env bash
# Device call 2: the full training recipe (2,500 steps at batch 16,384, bf16 compute) for an Adam
# model and the paper's SGD recipe side by side on carried data, while the CPU cores build the
# test sets and generate more training data; then a planning smoke test with U curves.
source benchmarks/device/common.sh
export PYTHONPATH=$PWD/.devcarry/src:/tmp/site
cd .devcarry/src
( JAX_PLATFORMS=cpu timeout 330 python3 -m socdiff_jax data testsets --out /tmp/ts --size ${TS_SIZE:-200} \
    --workers 8 --time-limit 5 > "$W/logs/testsets.log" 2>&1; echo "testsets rc=$?" >> "$W/logs/testsets.log" ) &
TS=$!
( JAX_PLATFORMS=cpu timeout 380 python3 -m socdiff_jax data generate --n 400000 --workers 6 --per-scene 16 \
    --shard-size 32 --out /tmp/data --seed 303 --no-merge > "$W/logs/datagen.log" 2>&1; echo "datagen rc=$?" >> "$W/logs/datagen.log" ) &
python3 benchmarks/device/prep_data.py /tmp/train.npy ../data/*.npz 2>&1 | tail -4
export XLA_PYTHON_CLIENT_MEM_FRACTION=0.45
python3 -m socdiff_jax train --data /tmp/train.npy --out /tmp/run_adam --optimizer adam --lr 0.001 --dtype bfloat16 \
    --time-limit 300 --quiet > "$W/logs/train_adam.log" 2>&1 &
TA=$!
python3 -m socdiff_jax train --data /tmp/train.npy --out /tmp/run_sgd --dtype bfloat16 --time-limit 300 --quiet \
    > "$W/logs/train_sgd.log" 2>&1
wait $TA
unset XLA_PYTHON_CLIENT_MEM_FRACTION
for r in adam sgd; do tail -9 "$W/logs/train_$r.log"; mkdir -p "$W/run_$r"; cp /tmp/run_$r/metrics.jsonl /tmp/run_$r/config.json /tmp/run_$r/summary.json "$W/run_$r/"
  python3 benchmarks/device/export_bf16.py /tmp/run_$r/model /tmp/ship_$r > /dev/null && tar czf "$OUT/model_$r.tgz" -C /tmp ship_$r; done
echo "train done at $(elapsed) s"
timeout 100 python3 benchmarks/device/plan_smoke.py /tmp/ship_adam "$W/plan_smoke.json" examples/*.json 2>&1 | grep '^{' | cut -c1-400
wait $TS; tail -c 400 "$W/logs/testsets.log"; echo
rm -rf /tmp/ts/runs/*/shards; tar czf "$OUT/testsets.tgz" -C /tmp ts
echo "testsets done at $(elapsed) s"
pkill -INT -f "data generate" ; sleep 5
python3 -m socdiff_jax data merge --out /tmp/data > /dev/null 2>&1
python3 - <<'PY'
import h5py, numpy as np, os
with h5py.File("/tmp/data/merged.h5") as f:
    g = np.asarray(f["global_solutions"])[np.asarray(f["global_success"], bool)]
    h = np.asarray(f["hybrid_solutions"])[np.asarray(f["hybrid_success"], bool)]
print("new data: global", g.shape, "hybrid", h.shape)
np.savez_compressed(os.environ["OUT"] + "/trajectories2_f16.npz", global_solutions=g.astype(np.float16),
                    hybrid_solutions=h.astype(np.float16))
PY
cp /tmp/data/data_card.* "$W/" 2>/dev/null
pack; echo "total $(elapsed) s"
