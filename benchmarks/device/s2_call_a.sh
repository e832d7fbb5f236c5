#!/usr/bin/env bash
# Session 2, device call A: the full training recipe (Adam, bf16, 2,500 steps at batch 16,384) with
# its wall time; normalised vs raw joint space at an equal 1,000-step budget; planner latency, floor,
# FLOPs and peak (bench_plan.py). CPU cores 4-15 finish the v1 test sets meanwhile (the dresser
# family; tabletop/cubby/merged shards are carried). Results persist in .devcache/ for the next call
# and are packed into $OUT after every stage.
source benchmarks/device/common.sh
ROOT=$PWD; C=$ROOT/.devcache; mkdir -p $C
export PYTHONPATH=$ROOT/.devcarry/src:/tmp/site
cd .devcarry/src
mkdir -p $C/v1 && tar xzf $ROOT/.devcarry/v1runs.tgz -C $C/v1
( JAX_PLATFORMS=cpu OMP_NUM_THREADS=1 taskset -c 4-15 timeout ${TS_S:-540} python3 -m socdiff_jax data testsets \
    --out $C/v1 --size 1800 --workers 12 --attempt-factor 1.6 > $W/logs/testsets.log 2>&1; \
  echo "testsets rc=$?" >> $W/logs/testsets.log ) &
python3 benchmarks/device/prep_data.py /tmp/train.npy $ROOT/.devcarry/data/*.npz 2>&1 | tail -1
tr() {  # name, extra args
  local name=$1; shift
  taskset -c 0-3 python3 -m socdiff_jax train --data /tmp/train.npy --out /tmp/$name --optimizer adam --lr 0.001 \
    --dtype bfloat16 --quiet "$@" > $W/logs/train_$name.log 2>&1
  tail -3 $W/logs/train_$name.log
  mkdir -p $W/train/$name && cp /tmp/$name/metrics.jsonl /tmp/$name/config.json /tmp/$name/summary.json $W/train/$name/
  python3 benchmarks/device/export_bf16.py /tmp/$name/model $C/models/$name > /dev/null
  echo "train $name done at $(elapsed) s"
}
tr full --time-limit ${FULL_S:-230}
tar czf "$OUT/model_full.tgz" -C $C/models full
tr norm1k --steps 1000 --time-limit 120
tr raw1k --steps 1000 --raw --time-limit 120
tar czf "$OUT/models_1k.tgz" -C $C/models norm1k raw1k; pack
taskset -c 0-3 timeout ${BENCH_S:-170} python3 benchmarks/bench_plan.py --set $ROOT/data/testsets/pilot/global.h5 \
  --model $ROOT/socdiff_jax/assets/default_model --out $W/bench/plan_h100_default.json \
  --sections latency,floor,flops,peak --buckets 0,8 --n-latency 4 --repeats 3 2>&1 | grep '^{' | cut -c1-400
echo "bench done at $(elapsed) s"; pack
wait; tail -c 400 $W/logs/testsets.log; echo
for s in global both hybrid; do cp $C/v1/$s.h5 $W/ 2>/dev/null; done; cp $C/v1/*.json $W/ 2>/dev/null
pack; echo "total $(elapsed) s"
