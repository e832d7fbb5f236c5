#!/usr/bin/env bash
# Session 2, device call A: the full training recipe (Adam, bf16, 2,500 steps at batch 16,384) and its
# wall time; normalised vs raw joint space at an equal 800-step budget, each evaluated on the pilot
# global set (60 problems, K = 500); then MJX 500 x 50 with simplified and full hulls (#4). (The v1 test sets are built on the CPU machine.) Results persist in .devcache/ for the next call
# on a warm machine and are packed into $OUT after every stage.
source benchmarks/device/common.sh
ROOT=$PWD; C=$ROOT/.devcache; mkdir -p $C
export PYTHONPATH=$ROOT/.devcarry/src:/tmp/site
cd .devcarry/src
python3 benchmarks/device/prep_data.py /tmp/train.npy $ROOT/.devdata/*.npz 2>&1 | tail -1
tr() {  # name, extra args
  local name=$1; shift
  /usr/bin/time -f "wall %e s" -o $W/logs/time_$name.txt taskset -c 0-3 python3 -m socdiff_jax train \
    --data /tmp/train.npy --out /tmp/$name --optimizer adam --lr 0.001 --dtype bfloat16 --quiet "$@" \
    > $W/logs/train_$name.log 2>&1
  tail -2 $W/logs/train_$name.log; cat $W/logs/time_$name.txt
  mkdir -p $W/train/$name && cp /tmp/$name/metrics.jsonl /tmp/$name/config.json /tmp/$name/summary.json $W/logs/time_$name.txt $W/train/$name/
  python3 benchmarks/device/export_bf16.py /tmp/$name/model $C/models/$name > /dev/null
  echo "train $name done at $(elapsed) s"
}
tr full --time-limit ${FULL_S:-240}
tar czf "$OUT/model_full.tgz" -C $C/models full; pack
tr norm1k --steps 800 --time-limit 80
tr raw1k --steps 800 --raw --time-limit 80
pack
mkdir -p /tmp/pilotg && ln -sf $ROOT/data/testsets/pilot/global.h5 /tmp/pilotg/global.h5
for m in norm1k raw1k; do
  SOCDIFF_SETS=global taskset -c 0-3 timeout ${EVAL_S:-60} python3 benchmarks/device/eval_sets.py $C/models/$m /tmp/pilotg \
    $W/eval_space/$m 60 20 $(( ${EVAL_S:-60} - 8 )) dynamic 2>&1 | grep '^{\|limit\|Error' | cut -c1-400
  echo "eval $m done at $(elapsed) s"
done
pack
LEFT=$(( 585 - $(elapsed) )); echo "mjx with ${LEFT} s left"
[ $LEFT -gt 60 ] && taskset -c 0-3 timeout $LEFT python3 benchmarks/bench_check.py --mjx-only --out $W/bench > $W/logs/mjx.log 2>&1
grep -A12 '"mjx"' $W/bench/bench_check_gpu.json | head -14; pack
pack; echo "total $(elapsed) s"
