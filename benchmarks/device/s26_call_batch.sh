#!/usr/bin/env bash
# Device call "batches" (#10, session 26): several problems per chain, then table rows planned that way.
# 1. bench_plan.py's throughput section in one process (no generator, nothing else on the GPU): the default planner
#    (K = 500, Pallas kernel, slices of 16, bucket 16) over BENCH_N Global problems whose scenes fill bucket 16 (so one
#    program a configuration), at each item of BENCH_P ("P" or "P:CHAIN", PlannerConfig.batch_chain: "while" is the
#    vmapped two while loops, "lockstep" one scan of T steps). Problems per second from a warm pass; each problem's
#    start step, verdict and choice beside those of the first item of the same P (same keys).
#    BENCH_P="" skips it, and so does leaving BENCH_P unset with VARIANTS (session 34). Session 30: BENCH_SECTIONS (default throughput; e.g. latency,throughput: the lone plan's
#    latency on BENCH_NLAT (default 4) spread problems at bucket 16 first) and BENCH_STEPS (bench_plan --sample-steps,
#    default 0: chain lengths, each a variant with the detector scaled, e.g. 0,64,32), BENCH_IK (bench_plan
#    --ik-device, default "default"; "default,cpu": the goal's IK on the GPU and on the host's CPU, each a variant of both sections).
#    Session 32: BENCH_CW (bench_plan --check-workers, default 0; e.g. 0,8: the chunks' final checks in 8 worker
#    processes, a variant of throughput) and BENCH_CPUS (the bench's taskset, default 0-3; the workers inherit it, so
#    e.g. 0-11 for BENCH_CW=0,8).
# 2. With VARIANTS set: s18_call_variants.sh for the rest of BUDGET, each variant's folders planned in chunks of CHUNK
#    (default 16; new folders: a folder resumes only at its own chunk), on TS_VERSION's sets (default v2; e.g.
#    v2_overlap10, experiments/overlap_subset.py's problems whose start overlaps the world boxes by over 10 litres).
# 0. With BENCH_COSTS=1 (session 27), first: bench_costs.py's value and gradient of the world boxes (XLA and the
#    Pallas kernel) and of the obstacles' frames (XLA) at K = 500 and 8,000 (P = 16), 16 obstacle slots, with each
#    compiled program's temporary memory -> bench/costs_frames.json.
# 0b. With CHAIN_TIME=1 (session 28): chain_memory.py --repeats 3 on CHAIN_P (default 16) Global problems, the default
#    and the oriented costs, with the Pallas kernel and with XLA's path (the oriented always take XLA's): each chain's
#    memory and its time alone in one process -> bench/chain_time_{pallas,xla}.json.
# 0c. With SELECT_BENCH=1 (session 30): bench_select.py, the final check with and without its report on the
#    candidates of SELECT_N (default 16) spread Global problems planned at 32 steps -> bench/select.json.
# 0d. With GOAL_BENCH=1 (session 31): bench_goal.py, a plan's stage before the chain (the Problem, the boxes, the IK
#    solve, the IV filter, the MuJoCo model, the mesh filter) part by part, IK on the GPU and on the CPU, on GOAL_N
#    (default 8) spread Global problems -> bench/goal.json.
# 0e. With AB_CW=W (session 32): ab_check_workers.py, evaluate's batch loop (P = 16, AB_STEPS default 32 steps, IK on
#    AB_IK, default cpu) over AB_N (default 32) spread Global problems with the checks here and in W workers, one
#    compiled planner, alternated twice, on cores AB_CPUS (default 0-11) -> bench/ab_cw.json.
# 0f. With AB_FK=1 (session 32): ab_report_fk.py, the same loop and problems with the report's final-pose FK as a
#    jitted JAX FK on the GPU (before session 32) and on the host, alternated twice -> bench/ab_fk.json.
# 0g. With AB_SKIP=1 (session 35): ab_kernel_skip.py, the same loop (P = 16, AB_SKIP_STEPS default 0 = the model's
#    256 steps) over AB_N spread Global problems with the cost kernel's gradient pass in full and skipping dead
#    blocks (CostConfig.kernel_skip_dead), two compiled planners, alternated twice -> bench/ab_skip.json.
# Carry: .whl_lite .devcarry/src .devcarry/franka_panda .devcarry/COMMIT .devcarry/jcc
[ -d /tmp/site/trimesh ] && SKIP_INSTALL=1
source benchmarks/device/common.sh
NO_DATAGEN=1
source benchmarks/device/start_datagen.sh
if [ -n "${BENCH_COSTS:-}" ]; then
  taskset -c 0-3 timeout ${BENCH_COSTS_S:-150} python3 benchmarks/bench_costs.py --K 500,8000 --B 16 --kernels xla,pallas \
    --frames world,oriented --repeats 5 --tag s27_frames --out $W/bench/costs_frames.json 2>&1 | grep '^bench_costs\|^checks\|Error\|Traceback' | cut -c1-1500
  echo "bench_costs done at $(elapsed) s"
fi
if [ -n "${CHAIN_TIME:-}" ]; then  # session 28: the chain alone, one process, world boxes (kernel, XLA) and frames
  for kern in pallas xla; do
    taskset -c 0-3 timeout ${CHAIN_TIME_S:-200} python3 benchmarks/chain_memory.py --set $ROOT/data/testsets/v2/global.h5 \
      --model $MODEL --k 500 --P ${CHAIN_P:-16} --variants "dynamic+rad~w=0.008333,dynamic+rad%obb~w=0.008333" \
      --kernel $kern --repeats 3 --tag s28_chain_time_$kern --out $W/bench/chain_time_$kern.json 2>&1 \
      | grep '^chain_memory\|Error\|Traceback' | cut -c1-600
  done
  echo "chain time done at $(elapsed) s"
fi
if [ -n "${SELECT_BENCH:-}" ]; then  # session 30: the final check's two forms on a chain's real candidates (host CPU)
  taskset -c 0-3 timeout ${SELECT_S:-150} python3 benchmarks/bench_select.py --set $ROOT/data/testsets/v2/global.h5 \
    --model $MODEL --n ${SELECT_N:-16} --k 500 --steps 32 --repeats 3 --out $W/bench/select.json 2>&1 \
    | grep '^{\|Error\|Traceback' | cut -c1-400 | tail -4
  echo "select bench done at $(elapsed) s"
fi
if [ -n "${AB_CW:-}" ]; then  # session 32: the checks here against AB_CW worker processes on one compiled planner
  taskset -c ${AB_CPUS:-0-11} timeout ${AB_S:-200} python3 benchmarks/ab_check_workers.py --set $ROOT/data/testsets/v2/global.h5 \
    --model $MODEL --n ${AB_N:-32} --k 500 --steps ${AB_STEPS:-32} --P 16 --workers $AB_CW --repeats 2 --bucket 16 \
    --kernel pallas --kernel-slice 16 --ik-device ${AB_IK:-cpu} --out $W/bench/ab_cw.json 2>&1 | grep '^{\|Error\|Traceback' | cut -c1-400 | tail -6
  echo "check-workers A/B done at $(elapsed) s"
fi
if [ -n "${AB_FK:-}" ]; then  # session 32: the report's FK on the device (as before) against the host's, one planner
  taskset -c ${AB_CPUS:-0-11} timeout ${AB_S:-200} python3 benchmarks/ab_report_fk.py --set $ROOT/data/testsets/v2/global.h5 \
    --model $MODEL --n ${AB_N:-32} --k 500 --steps ${AB_STEPS:-32} --P 16 --repeats 2 --bucket 16 \
    --kernel pallas --kernel-slice 16 --ik-device ${AB_IK:-cpu} --out $W/bench/ab_fk.json 2>&1 | grep '^{\|Error\|Traceback' | cut -c1-400 | tail -6
  echo "report-FK A/B done at $(elapsed) s"
fi
if [ -n "${AB_SKIP:-}" ]; then  # session 35: the kernel's gradient pass skipping dead blocks, or not
  taskset -c ${AB_CPUS:-0-11} timeout ${AB_S:-300} python3 benchmarks/ab_kernel_skip.py --set $ROOT/data/testsets/v2/global.h5 \
    --model $MODEL --n ${AB_N:-32} --k 500 --steps ${AB_SKIP_STEPS:-0} --P 16 --repeats 2 --bucket 16 \
    --kernel pallas --kernel-slice 16 --ik-device ${AB_IK:-cpu} --out $W/bench/ab_skip.json 2>&1 | grep '^{\|Error\|Traceback' | cut -c1-400 | tail -8
  echo "kernel-skip A/B done at $(elapsed) s"
fi
if [ -n "${GOAL_BENCH:-}" ]; then  # session 31: a plan's stage before the chain, part by part (NOTES row 25)
  taskset -c 0-3 timeout ${GOAL_S:-150} python3 benchmarks/bench_goal.py --set $ROOT/data/testsets/v2/global.h5 \
    --model $MODEL --n ${GOAL_N:-8} --repeats 9 --ik-device default,cpu --out $W/bench/goal.json 2>&1 \
    | grep '^{"median\|Error\|Traceback' | cut -c1-600 | tail -3
  echo "goal bench done at $(elapsed) s"
fi
if [ -n "${VARIANTS:-}" ] && [ -z "${BENCH_P+x}" ]; then  # session 34: the default bench ran by mistake before the variants (148 s)
  BP=""; echo "BENCH_P unset with VARIANTS: no throughput bench (give BENCH_P to run one first)"
else
  BP=${BENCH_P-1,8:while,8:lockstep,16:lockstep}
fi
if [ -n "$BP" ]; then
  taskset -c ${BENCH_CPUS:-0-3} timeout ${BENCH_S:-330} python3 benchmarks/bench_plan.py --set $ROOT/data/testsets/v2/${BENCH_SET:-global}.h5 --model $MODEL \
    --k 500 --sections ${BENCH_SECTIONS:-throughput} --buckets 16 --kernel pallas --kernel-slice 16 --order-bucket 16 --only-bucket 16 \
    --warmup-only --n-throughput ${BENCH_N:-48} --P "$BP" --sample-steps ${BENCH_STEPS:-0} --n-latency ${BENCH_NLAT:-4} \
    --ik-device ${BENCH_IK:-default} --check-workers ${BENCH_CW:-0} \
    --out $W/bench/batch_s26${BENCH_TAG:-}.json \
    --tag s26_batch${BENCH_TAG:-} 2>&1 | grep '^{\|Error\|Traceback' | cut -c1-1500
  echo "bench done at $(elapsed) s"; pack > /dev/null
fi
cd "$ROOT"
if [ -n "${VARIANTS:-}" ]; then
  CHUNK=${CHUNK:-16} NO_DATAGEN=1 BUDGET=$(( ${BUDGET:-575} - $(elapsed) )) bash benchmarks/device/s18_call_variants.sh
else
  pack_cache; pack; echo "total $(elapsed) s"
fi
