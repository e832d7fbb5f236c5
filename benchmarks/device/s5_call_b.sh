#!/usr/bin/env bash
# Session 5, device call B (#9, #8, #10): the shipped model on the whole v1 sets (1,800 global, 1,111 hybrid,
# 1,108 both) at P problems per chain (default 1: NOTES row 3 found P = 16 slower per problem), planned in interleaved order (evaluate(interleave=True), sorted by
# bucket within blocks of 8 chunks), so wherever the budget stops a set its records are an evenly spread sample;
# the summary's plan time is the batch throughput over the set. With AGREE=1 the kernel agreement check (w = 0, both
# kernels in one process) runs first once per warm machine and picks the kernel; else KER (default pallas, as session 4). Resumable: on a warm machine call again
# with SETS= / SET_S= / BUDGET= and it continues the same folders. Harvests the background data generator.
# Carry: .whl_core .devcarry/src .devcarry/franka_panda .devcarry/COMMIT (later warm calls may drop .whl_core)
[ -d /tmp/site/trimesh ] && SKIP_INSTALL=1
source benchmarks/device/common.sh
source benchmarks/device/start_datagen.sh
BUDGET=${BUDGET:-540}
[ -n "${AGREE:-}" ] && source benchmarks/device/agree_kernel.sh
# On a fresh machine, RESUME_FROM=experiments/results/eval_h200_s5_20261213 (committed, so it travels with the
# tree) seeds the folders: evaluate() resumes them (same chunking and settings; run.json says which). Several
# folders, space-separated, seed each set from the first that holds it (e.g. Both from one session, Hybrid from another).
# EVAL_VARIANT (default dynamic): the planner variant (eval_sets.py's names, e.g. dynamic+rad); OBSTACLE_BUCKET
# (default 16) must match the folders resumed (an ablation folder started at 48 resumes only at 48).
# KERNEL_SLICE (default 0): CostConfig.kernel_slice; 16 sums the kernel's obstacle columns in slices of 16, the same
# bits at every bucket (a folder started with it records kernel_slice in its meta and resumes only with it).
EV=${EVAL_VARIANT:-dynamic}
if [ -n "${RESUME_FROM:-}" ]; then
  for R in $RESUME_FROM; do for s in global hybrid both; do
    [ -d "$W/eval_full/$EV/$s" ] || [ ! -d "$ROOT/$R/$s" ] || { mkdir -p $W/eval_full/$EV; cp -r "$ROOT/$R/$s" $W/eval_full/$EV/$s; echo "seeded $EV/$s from $R"; }
  done; done
fi
# EVAL_MODEL: the model directory the resumed folders' run.json names (a resume must match it), e.g. /tmp/ship_pool
# for eval_h100_s7_pool_20261214; a missing one is a copy of the shipped model (which that one is since session 7).
M=${EVAL_MODEL:-$MODEL}
[ "$M" != "$MODEL" ] && [ ! -d "$M" ] && { mkdir -p "$M"; cp "$MODEL/config.json" "$MODEL/params.npz" "$M/"; }
KER=$(cat /tmp/kernel_choice 2>/dev/null || echo ${KER:-pallas}); echo "kernel $KER"
LEFT=$(( BUDGET - 45 - $(elapsed) )); echo "eval with $LEFT s"
# WORKERS=n (default 1): n evaluation processes share the GPU and the folders (evaluate(worker=(i, n)): worker i
# plans chunks c % n == i), each on its own 4 cores (0-3, 4-7, ...; so at most 4, and with NO_DATAGEN=1: the
# generator uses cores 4-15) and 0.8/n of the GPU memory. If one plan leaves the GPU idle while the host works (its
# time grew 1.6x beside a CPU load in session 11), n plans in flight fill those gaps: the records' plan times are
# then throughput, not latency (each record says "worker": [i, n]).
NW=${WORKERS:-1}; EPIDS=""
[ $LEFT -gt 60 ] && for i in $(seq 0 $(( NW - 1 ))); do
  WENV=""; [ "$NW" -gt 1 ] && WENV="SOCDIFF_WORKER=$i/$NW XLA_PYTHON_CLIENT_MEM_FRACTION=$(python3 -c "print(round(0.8 / $NW, 3))")"
  env $WENV SOCDIFF_SETS=${SETS:-global,hybrid,both} SOCDIFF_SET_S=${SET_S:-inf} SOCDIFF_SET_S_LIST=${SET_S_LIST:-} \
    SOCDIFF_KERNEL=$KER SOCDIFF_KERNEL_SLICE=${KERNEL_SLICE:-0} SOCDIFF_BUCKET=${OBSTACLE_BUCKET:-16} SOCDIFF_ORDER_BUCKET=16 SOCDIFF_INTERLEAVE=1 \
    taskset -c $(( 4 * i ))-$(( 4 * i + 3 )) timeout $(( LEFT + 15 )) python3 benchmarks/device/eval_sets.py $M $TS \
    $W/eval_full 1800 ${P:-1} $LEFT $EV 2>&1 | grep '^{\|limit\|Error\|taskset' | cut -c1-700 &
  EPIDS="$EPIDS $!"
done
finish_call eval trajectories_s5_f16.npz
