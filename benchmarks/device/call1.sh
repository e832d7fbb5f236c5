#!/usr/bin/env bash
# First device call: environment check, GPU benchmarks while 14 CPU workers generate expert
# data, two short trainings side by side (paper SGD recipe, Adam), then a planning smoke test.
source benchmarks/device/common.sh
export PYTHONPATH=$PWD/.devcarry/src:/tmp/site   # the committed snapshot, not the live tree
DATA_S=${DATA_S:-240}; TRAIN_S=${TRAIN_S:-140}
( cd .devcarry/src && JAX_PLATFORMS=cpu OMP_NUM_THREADS=1 timeout "$DATA_S" python3 -m socdiff_jax data generate \
    --n 400000 --workers 14 --out /tmp/data --seed 101 --shard-size 10 --no-merge \
    > "$W/logs/datagen.log" 2>&1; echo "datagen rc=$?" >> "$W/logs/datagen.log" ) &
DATAGEN=$!
cd .devcarry/src
python3 benchmarks/bench_train.py --batch 16384 --steps 10 --chain --out "$W/bench" > "$W/logs/bench_train.log" 2>&1; tail -2 "$W/logs/bench_train.log"
python3 benchmarks/bench_train.py --batch 16384 --steps 10 --chain --dtype bfloat16 --out "$W/bench" > "$W/logs/bench_train_bf16.log" 2>&1; tail -2 "$W/logs/bench_train_bf16.log"
python3 benchmarks/bench_costs.py --repeats 5 --out "$W/bench/costs_gpu.json" > "$W/logs/bench_costs.log" 2>&1; tail -2 "$W/logs/bench_costs.log"
echo "benches done at $(elapsed) s"
wait $DATAGEN
tail -c 600 "$W/logs/datagen.log"; echo
python3 -m socdiff_jax data merge --out /tmp/data > "$W/logs/merge.log" 2>&1; tail -1 "$W/logs/merge.log"
python3 - <<'PY'
import h5py, numpy as np, os
with h5py.File("/tmp/data/merged.h5") as f:
    g = np.asarray(f["global_solutions"])[np.asarray(f["global_success"], bool)]
    h = np.asarray(f["hybrid_solutions"])[np.asarray(f["hybrid_success"], bool)]
    print("global", g.shape, "hybrid", h.shape, "scene types", np.bincount(np.asarray(f["scene_type"])))
# float16 (about 1e-3 rad) keeps the archive of solutions under the 16 MiB a returned file may have.
np.savez_compressed(os.environ["OUT"] + "/trajectories_f16.npz", global_solutions=g.astype(np.float16),
                    hybrid_solutions=h.astype(np.float16))
PY
cp /tmp/data/data_card.* "$W/" 2>/dev/null
echo "data done at $(elapsed) s"
export XLA_PYTHON_CLIENT_MEM_FRACTION=0.45
python3 -m socdiff_jax train --data /tmp/data/merged.h5 --data-key all --out /tmp/run_sgd --time-limit "$TRAIN_S" --quiet > "$W/logs/train_sgd.log" 2>&1 &
python3 -m socdiff_jax train --data /tmp/data/merged.h5 --data-key all --out /tmp/run_adam --optimizer adam --lr 0.001 --time-limit "$TRAIN_S" --quiet > "$W/logs/train_adam.log" 2>&1
wait
tail -6 "$W/logs/train_sgd.log" "$W/logs/train_adam.log"
for r in sgd adam; do mkdir -p "$W/run_$r"; cp /tmp/run_$r/metrics.jsonl /tmp/run_$r/config.json /tmp/run_$r/summary.json "$W/run_$r/" 2>/dev/null; done
tar czf "$OUT/models.tgz" -C /tmp run_sgd/model run_adam/model
echo "train done at $(elapsed) s"
unset XLA_PYTHON_CLIENT_MEM_FRACTION
timeout 120 python3 benchmarks/device/plan_smoke.py /tmp/run_adam/model "$W/plan_smoke.json" examples/*.json 2>&1 | grep -v Warning | tail -6
pack; echo "total $(elapsed) s"
