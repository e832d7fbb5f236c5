#!/usr/bin/env bash
# Device call "speed, then evaluate" (#10 then #9, session 20): s19_call_speed.sh's two questions, trimmed to what
# decides how the sets are planned, then the default planner over the three v2 sets for the rest of the call, in the
# mode NEXT.md's rule picks from the answers (so one machine start serves both; device starts were scarce):
# 1. bench_chain_parts.py at obstacle bucket 48 (BUCKETS, default "48"): the guided step's costs for the kernel
#    forms pallas, pallas_padded, pallas_s16 and xla (parts_s19_b48.json);
# 2. bucket_agreement.py: whole plans of the default at buckets 16 and 48 with slices of 16
#    (bucket_agreement_s19_slice16.json: `identical`, `chain_ratio_to_reference`);
# 3. the rule: if that file says identical and its chain at 48 costs >= RATIO (default 1.3) times 16, plan with each
#    scene's own bucket and sliced columns (OBSTACLE_BUCKET=16 KERNEL_SLICE=16) into new folders; otherwise continue
#    the committed bucket-48 folders (RESUME_FROM). $W/logs/decision.txt says which and why.
# 4. s5_call_b.sh with the rest of CALL_BUDGET (default 590 s), three processes (WORKERS), sets hybrid, global, both;
#    each set's limit from what it has left (set_shares.py; SET_S_LIST overrides).
# FORCE_MODE=slice|b48 skips the rule and the agreement (which only feeds the rule); with SKIP_SPEED=1 also the speed
# parts (a later call evaluates only); without it, BUCKETS="16 32" times the costs' forms there first (#10). The slice
# mode continues the committed folders of session 20 (SLICE_FROM, default experiments/results/eval_h200_s20_v2_20261223/<variant>;
# a warm machine's own folders come first), the b48 mode those of sessions 18-19.
# Carry: .whl_lite .devcarry/src .devcarry/franka_panda .devcarry/COMMIT .devcarry/jcc
[ -d /tmp/site/trimesh ] && SKIP_INSTALL=1
source benchmarks/device/common.sh
NO_DATAGEN=1; TS_VERSION=${TS_VERSION:-v2}
source benchmarks/device/start_datagen.sh
if [ -z "${SKIP_SPEED:-}" ]; then
  for b in ${BUCKETS-48}; do
    taskset -c 0-3 timeout ${PART_S:-170} python3 benchmarks/bench_chain_parts.py --set $TS/global.h5 --model $MODEL \
      --sections costs --kernels pallas,pallas_padded,pallas_s16,xla --bucket $b --repeats 3 \
      --out $W/bench/parts_s19_b$b.json --tag s19_b$b 2>&1 | grep '^{\|Error' | cut -c1-900
    echo "parts bucket $b done at $(elapsed) s"; pack > /dev/null
  done
  [ -n "${FORCE_MODE:-}" ] || taskset -c 0-3 timeout ${AGREE_S:-200} python3 benchmarks/bucket_agreement.py --set $TS/global.h5 --model $MODEL \
    --n ${AGREE_N:-4} --buckets 16,48 --kernel pallas --kernel-slice 16 \
    --out $W/bench/bucket_agreement_s19_slice16.json 2>&1 | grep '^{"identical\|Error\|^->' | cut -c1-600
  echo "bucket agreement (slice 16) done at $(elapsed) s"; pack > /dev/null
fi
decide() {  # the rule, from the agreement file: "slice (why)" or "b48 (why)"
  python3 - "$W/bench/bucket_agreement_s19_slice16.json" "${RATIO:-1.3}" <<'EOF'
import json, sys
try:
    d = json.load(open(sys.argv[1]))
except (OSError, ValueError) as exc:
    print(f"b48 (no agreement result: {type(exc).__name__})"); raise SystemExit
r = d.get("chain_ratio_to_reference", {}).get("48")
ok = bool(d.get("identical")) and r is not None and r >= float(sys.argv[2])
print(("slice" if ok else "b48") + f" (identical {d.get('identical')}, chain ratio 48/16 {r}, rule >= {sys.argv[2]})")
EOF
}
if [ -n "${FORCE_MODE:-}" ]; then MODE="$FORCE_MODE (forced)"; else MODE=$(decide); fi
echo "mode: $MODE" | tee $W/logs/decision.txt
cd "$ROOT"
LEFT=$(( ${CALL_BUDGET:-590} - $(elapsed) ))
EV="dynamic+rad~w=0.008333"
if [ "${MODE%% *}" = slice ]; then
  B=16; S=16; RF="${SLICE_FROM:-experiments/results/eval_h200_s20_v2_20261223/$EV}"
else
  B=48; S=0; RF="experiments/results/eval_h100_s19_v2_20261222/$EV experiments/results/ablate_h100_s18_v2_20261222/$EV"
fi
# each set's share of what s5_call_b.sh will have for evaluation (its LEFT: BUDGET - 45 - its start-up), from what
# each set has left (set_shares.py: the warm machine's folders first, then the resumed ones; RATE problems/s)
RFS=""; for R in $RF; do RFS="$RFS $ROOT/$R"; done
SET_S_LIST=${SET_S_LIST:-$(python3 benchmarks/device/set_shares.py $(( LEFT - 55 )) ${SETS:-hybrid,global,both} \
  "$W/eval_full/$EV" $RFS --rate ${RATE_PS:-1.6})}
echo "eval with $LEFT s, set limits $SET_S_LIST"
env SKIP_INSTALL=1 NO_DATAGEN=1 TS_VERSION=v2 EVAL_MODEL=/tmp/ship_pool EVAL_VARIANT="$EV" OBSTACLE_BUCKET=$B \
  KERNEL_SLICE=$S RESUME_FROM="$RF" SETS=${SETS:-hybrid,global,both} SET_S_LIST=$SET_S_LIST WORKERS=${WORKERS:-3} \
  BUDGET=$LEFT bash benchmarks/device/s5_call_b.sh
