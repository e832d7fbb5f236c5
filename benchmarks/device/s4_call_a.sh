#!/usr/bin/env bash
# Session 4, device call A2 (#10, #12, #6): one plan's latency with the Pallas cost kernel and with XLA's
# path in one run (the ratio; bit-identical warm plans for #12), the unguided floor; and why the
# background data generator of call A harvested nothing (status counts of its shard summaries).
# Carry: .whl_core .devcarry
[ -d /tmp/site/mujoco ] && SKIP_INSTALL=1
source benchmarks/device/common.sh
source benchmarks/device/start_datagen.sh
for KER in pallas xla; do
  SEC=latency; [ $KER = pallas ] && SEC=latency,floor
  taskset -c 0-3 timeout ${PLAN_S:-110} python3 benchmarks/bench_plan.py --set $TS/global.h5 --model $MODEL \
    --out $W/bench/plan_$KER.json --sections $SEC --buckets 8 --n-latency ${N_LAT:-2} --repeats 2 --kernel $KER \
    --tag s4_$KER > $W/logs/plan_$KER.log 2>&1; grep '^{\|Error' $W/logs/plan_$KER.log | cut -c1-400
  echo "plan $KER done at $(elapsed) s"; pack > /dev/null
done
python3 - <<'PY' 2>&1 | tail -15
import collections, glob, json, h5py
c, err = collections.Counter(), collections.Counter()
for p in sorted(glob.glob("/tmp/data/shards/shard_*.h5"))[:400]:
    try:
        with h5py.File(p) as f: s = json.loads(f.attrs["summary"])
    except Exception as e: c["unreadable"] += 1; continue
    for a in s["attempts"]:
        c[a["status"]] += 1
        if "error" in a: err[a["error"][:160]] += 1
print("datagen statuses", dict(c)); print("errors", err.most_common(3))
PY
tail -c 600 /tmp/datagen.log; echo
pack; echo "total $(elapsed) s"
