#!/usr/bin/env bash
# Device call "train on the whole archive, then evaluate it paired" (#6, session 24): the data-size curve's full-scale
# point at 213,774 trajectories. The full recipe (the shipped model's: Adam lr 1e-3, bf16 compute, 2,500 steps at batch
# 16,384, seed 0) on every archive that `data/archive/INDEX.tsv` sends to .devdata/ (13 files, 213,774 verified
# trajectories of sessions 10-24; none of them is in the 105,912-trajectory pool the shipped `ship_pool` learned from),
# then that model with the default planner (dynamic+rad, w = 0.1 / 12, each scene's own bucket with slices of 16) on
# the interleaved v2 set SET (default global), the same problems in the same order as the default's committed folder
# (`experiments/results/eval_h200_s20_v2_20261223/dynamic+rad~w=0.008333`), so `paired_compare.py` sets the two
# models side by side problem by problem.
# The archives (33 MiB) and the tree (38 MiB) do not fit one carry with the wheels. Either leave the tracked files this
# call does not read out of the working tree for it (`benchmarks/device/slim_tree.sh`: experiments/results and the v1 and
# pilot test sets, 26 MiB; `git checkout -- .` brings them back) and carry .devdata whole, or stage the archives over
# two calls of one warm machine: a call with part of them runs `mkdir -p /tmp/stage && cp .devdata/*.npz /tmp/stage/` (STAGE below) before
# its own work; this call copies what it carries and trains only when every INDEX.tsv archive is in /tmp/stage with its
# sha256 (else it says which are missing and stops, spending no GPU time).
# Returns: results.tgz ($W/run_all: the training's metrics, config and summary; $W/eval_all/<variant>/<set>; logs) and
# model_all.tgz (the bf16 export, as the shipped model's files).
# Carry: .devcarry/src .devcarry/franka_panda .devcarry/COMMIT and the .devdata files not yet staged (the wheels and
# the compilation cache stay on a warm machine from its earlier calls).
# Env: TRAIN_S (training time limit, default 300 s; the H200 ran the recipe in 238 s with its compile), BUDGET (default
# 575 s for the whole call), SET (default global), WORKERS (default 3 evaluation processes), TRAIN_ARGS (more `socdiff
# train` arguments, e.g. "--steps 3 --batch 32" for a dry run on a CPU with BUDGET=1, which skips the evaluation).
[ -d /tmp/site/trimesh ] && SKIP_INSTALL=1
source benchmarks/device/common.sh
NO_DATAGEN=1; TS_VERSION=v2
source benchmarks/device/start_datagen.sh
mkdir -p /tmp/stage && cp "$ROOT"/.devdata/*.npz "$ROOT"/.devstage/*/*.npz /tmp/stage/ 2>/dev/null
python3 - "$ROOT/data/archive/INDEX.tsv" /tmp/stage <<'EOF' || { echo "archives missing: not training"; pack > /dev/null; exit 3; }
import hashlib, pathlib, sys
want = {}
for line in open(sys.argv[1]):
    f = line.rstrip("\n").split("\t")
    if line.startswith("#") or len(f) < 4 or not f[2].startswith(".devdata/") or not f[2].endswith(".npz"):
        continue
    want[pathlib.Path(f[2]).name] = f[3]
stage = pathlib.Path(sys.argv[2])
bad = [n for n, h in sorted(want.items())
       if not (stage / n).is_file() or hashlib.sha256((stage / n).read_bytes()).hexdigest() != h]
print(f"staged {len(want) - len(bad)} of {len(want)} archives" + (f"; missing or changed: {' '.join(bad)}" if bad else ""))
sys.exit(1 if bad else 0)
EOF
python3 benchmarks/device/prep_data.py /tmp/train_all.npy /tmp/stage/*.npz 2>&1 | tail -1
taskset -c 0-15 timeout $(( ${TRAIN_S:-300} + 60 )) python3 -m socdiff_jax train --data /tmp/train_all.npy --out /tmp/run_all \
  --optimizer adam --lr 0.001 --dtype bfloat16 --time-limit ${TRAIN_S:-300} --quiet ${TRAIN_ARGS:-} > "$W/logs/train_all.log" 2>&1
tail -4 "$W/logs/train_all.log"; mkdir -p "$W/run_all"
cp /tmp/run_all/metrics.jsonl /tmp/run_all/config.json /tmp/run_all/summary.json "$W/run_all/" 2>/dev/null
python3 benchmarks/device/export_bf16.py /tmp/run_all/model /tmp/ship_all > /dev/null \
  && tar czf "$OUT/model_all.tgz" -C /tmp ship_all
echo "train done at $(elapsed) s"; pack > /dev/null
EV="dynamic+rad~w=0.008333"
LEFT=$(( ${BUDGET:-575} - 20 - $(elapsed) )); NW=${WORKERS:-3}; EPIDS=""; echo "eval of /tmp/ship_all on ${SET:-global} with $LEFT s"
[ $LEFT -gt 90 ] && [ -d /tmp/ship_all ] && for i in $(seq 0 $(( NW - 1 ))); do
  env SOCDIFF_WORKER=$i/$NW XLA_PYTHON_CLIENT_MEM_FRACTION=$(python3 -c "print(round(0.8 / $NW, 3))") \
    SOCDIFF_SETS=${SET:-global} SOCDIFF_SET_S=inf SOCDIFF_SET_S_LIST= SOCDIFF_KERNEL=pallas SOCDIFF_KERNEL_SLICE=16 \
    SOCDIFF_BUCKET=16 SOCDIFF_ORDER_BUCKET=16 SOCDIFF_INTERLEAVE=1 \
    taskset -c $(( 4 * i ))-$(( 4 * i + 3 )) timeout $(( LEFT + 15 )) python3 benchmarks/device/eval_sets.py /tmp/ship_all $TS \
    $W/eval_all 1800 1 $LEFT "$EV" 2>&1 | grep '^{\|limit\|Error\|Traceback' | cut -c1-700 &
  EPIDS="$EPIDS $!"
done
for pid in $EPIDS; do wait "$pid"; done
echo "eval done at $(elapsed) s"; pack; echo "total $(elapsed) s"
