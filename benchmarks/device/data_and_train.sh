#!/usr/bin/env bash
# Device call: expert data on the CPU cores while the GPU runs the benchmarks, then training.
# Env: DATA_S (seconds of data generation), TRAIN_S (training time limit), STEPS, WORKERS.
source benchmarks/device/common.sh
DATA_S=${DATA_S:-300}; TRAIN_S=${TRAIN_S:-180}; STEPS=${STEPS:-2500}; WORKERS=${WORKERS:-14}
PER_SCENE=${PER_SCENE:-}
( JAX_PLATFORMS=cpu OMP_NUM_THREADS=1 timeout "$DATA_S" python3 -m socdiff_jax data generate \
    --n 400000 --workers "$WORKERS" --out /tmp/data --seed 101 --shard-size 25 --no-merge $PER_SCENE \
    > "$W/logs/datagen.log" 2>&1; echo "datagen rc=$?" >> "$W/logs/datagen.log" ) &
DATAGEN=$!
# GPU benchmarks while the CPUs generate (each saves JSON under $OUT/bench).
python3 benchmarks/bench_train.py --batch 16384 --steps 10 --chain --out "$W/bench" > "$W/logs/bench_train.log" 2>&1; tail -3 "$W/logs/bench_train.log"
python3 benchmarks/bench_train.py --batch 16384 --steps 10 --chain --dtype bfloat16 --out "$W/bench" > "$W/logs/bench_train_bf16.log" 2>&1; tail -3 "$W/logs/bench_train_bf16.log"
python3 benchmarks/bench_costs.py --out "$W/bench/costs_gpu.json" > "$W/logs/bench_costs.log" 2>&1; tail -3 "$W/logs/bench_costs.log"
echo "benches done at $(elapsed) s"
wait $DATAGEN
tail -5 "$W/logs/datagen.log"
python3 -m socdiff_jax data merge --out /tmp/data > "$W/logs/merge.log" 2>&1; tail -2 "$W/logs/merge.log"
python3 - <<'PY'
import h5py, numpy as np, os, json
out = "/tmp/o"
with h5py.File("/tmp/data/merged.h5") as f:
    g = np.asarray(f["global_solutions"])[np.asarray(f["global_success"], bool)]
    h = np.asarray(f["hybrid_solutions"])[np.asarray(f["hybrid_success"], bool)] if "hybrid_solutions" in f else np.zeros((0, 50, 7), np.float32)
    st = np.asarray(f["scene_type"])
print("global", g.shape, "hybrid", h.shape, "scene types", np.bincount(st))
# float16 (about 1e-3 rad) keeps the archive of solutions under the 16 MiB a returned file may have.
np.savez_compressed(os.environ["OUT"] + "/trajectories_f16.npz", global_solutions=g.astype(np.float16), hybrid_solutions=h.astype(np.float16))
PY
cp /tmp/data/data_card.* "$W/" 2>/dev/null
echo "data done at $(elapsed) s"
python3 -m socdiff_jax train --data /tmp/data/merged.h5 --data-key all --out /tmp/run --steps "$STEPS" \
    --batch 16384 --time-limit "$TRAIN_S" > "$W/logs/train.log" 2>&1; echo "train rc=$?"; tail -15 "$W/logs/train.log"
cp /tmp/run/metrics.jsonl /tmp/run/config.json /tmp/run/summary.json "$W/" 2>/dev/null
tar czf "$OUT/model.tgz" -C /tmp/run model
pack; echo "total $(elapsed) s"
