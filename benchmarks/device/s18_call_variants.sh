#!/usr/bin/env bash
# Device call "variants in parallel" (#9, session 18): each variant of VARIANTS in its own evaluation process on its
# interleaved v2 set (VARIANT_SETS, default Both), all at once on one GPU (process i on cores 4i..4i+3 with 0.8/n of the GPU memory), so each
# gets the whole budget and the compiles overlap (session 14: three processes plan 1.19-1.24x the problems per second
# of one). Variant names are eval_sets.py's, with ~FIELD=VALUE for a guidance field (e.g. dynamic+rad~w=0.008333).
# Folders: $W/ablate/<variant>/<set> ($W/ablate_<TS_VERSION> for a version other than v2: session 28's second call on
# a warm machine planned the v2_overlap10 problems into the first call's v2 folders, over its chunks 0-3); SEED_FROM
# (committed folders of <variant>/<set>, in the tree, space-separated: the first that holds a pair seeds it; FOLDER@VERSION
# for slots of another test-set version, see "Seeds" below) seeds a fresh machine's so the call continues them (same
# bucket and settings, or evaluate() refuses the resume).
# Plan times of processes sharing the GPU are throughput shares, not latency (the records say so: "worker" is unset,
# so record it here in logs/parallel.txt).
# The expert data generator (#6) runs on the cores left (DATAGEN_CORES, default 4n..15) unless NO_DATAGEN is set.
# Carry: .whl_lite .devcarry/src .devcarry/franka_panda .devcarry/COMMIT [.devcarry/jcc]
# Env: VARIANTS, VARIANT_SETS (one set per variant, in VARIANTS' order, e.g. "hybrid global"; default both for each:
# session 25, so one call can carry Table 1's and 3's rows on Global and Hybrid), SET_S (default: the budget), BUDGET (default 560), OBSTACLE_BUCKET (default 48), KERNEL_SLICE (default 0;
# 16 with OBSTACLE_BUCKET=16 plans each scene at its own bucket with the same bits, as session 20's folders), TS_VERSION (default v2),
# A VARIANT_SETS entry "set@VERSION" (session 39) plans that slot on data/testsets/VERSION/set.h5 into
# $W/ablate_VERSION (e.g. both@v2_retry: experiments/retry_subset.py's problems), the others on TS_VERSION's.
# CHUNK (problems per plan_batch call, default 1; a folder resumes only at the chunk it was begun with: session 26).
# CHUNKS (session 35): one chunk per variant, in VARIANTS' order (e.g. "8 8 1 1": new respaced folders beside chunk-1
# folders resumed in one call); default CHUNK for each. An entry may list one chunk a set of the slot's VARIANT_SETS
# entry (session 41: "1,8,8" with "both,global,hybrid": Both's chunk-1 folder resumed, then new folders in chunks of 8).
# IK_DEVICE (PlannerConfig.ik_device, default "default"; "cpu": the goal's IK on the host, session 30).
# CHECK_WORKERS (PlannerConfig.check_workers, default 0; session 32: e.g. 3, the final checks in worker processes on
# the process's own 4 cores, which they inherit from its taskset).
# A queue in one slot (session 36): a VARIANTS entry "a,b" runs a then b in that slot's process, on its set and
# chunk, b with what a left of the time (so a folder near its end hands its slot on: session 36's third call left
# three of four slots idle after 320 s). Each queued variant compiles its own planner.
# A VARIANT_SETS entry may list several sets, "both,global,hybrid" (session 40: a slot whose folder finished early
# stayed idle): the slot runs each variant of its queue on each set in turn (eval_sets.py's order: variant, then set),
# with what the earlier ones left of the time; "global,hybrid@VERSION" plans them all on that version's sets.
# SLOT_WORKERS (session 43): one "i/n" a slot, in VARIANTS' order, or "-" (default: "-" for each): slots naming the
# same folders share them as evaluate's workers (chunk c to worker c mod n; eval_sets.py's SOCDIFF_WORKER), e.g.
# "0/2 1/2 - -" runs the first two slots' queue on one folder at twice the rate, once the four slots' folders are
# unequal (session 43: the ensemble's Both folder was to finish two calls before its Global and Hybrid ones). The
# worker applies to every folder of the slot; each folder shared must have all n workers, each once.
# VALIDATE_ONLY=1: check the arguments above and exit (0: the call would start; tests/test_device_scripts.py).
[ -d /tmp/site/trimesh ] && SKIP_INSTALL=1
read -r -a VS <<< "${VARIANTS:?VARIANTS is required}"
NV=${#VS[@]}
read -r -a SS <<< "${VARIANT_SETS:-}"
[ "${#SS[@]}" -eq 0 ] || [ "${#SS[@]}" -eq "$NV" ] || { echo "VARIANT_SETS names ${#SS[@]} sets for $NV variants"; exit 2; }
for i in $(seq 0 $(( NV - 1 ))); do
  SS[$i]=${SS[$i]:-both}
  VR[$i]=${TS_VERSION:-v2}; case ${SS[$i]} in *@*) VR[$i]=${SS[$i]#*@}; SS[$i]=${SS[$i]%%@*};; esac
  for s in ${SS[$i]//,/ }; do
    case $s in global|both|hybrid) ;; *) echo "VARIANT_SETS: unknown set $s (global, both or hybrid)"; exit 2;; esac
    [ -f "data/testsets/${VR[$i]}/$s.h5" ] || { echo "VARIANT_SETS: no data/testsets/${VR[$i]}/$s.h5"; exit 2; }
  done
  AS[$i]=ablate; [ "${VR[$i]}" = v2 ] || AS[$i]=ablate_${VR[$i]}
done
read -r -a CS <<< "${CHUNKS:-}"
[ "${#CS[@]}" -eq 0 ] || [ "${#CS[@]}" -eq "$NV" ] || { echo "CHUNKS names ${#CS[@]} chunks for $NV variants"; exit 2; }
for i in $(seq 0 $(( NV - 1 ))); do
  CS[$i]=${CS[$i]:-${CHUNK:-1}}
  NC=0; for c in ${CS[$i]//,/ }; do
    case $c in ''|*[!0-9]*|0) echo "CHUNKS: ${CS[$i]} is not a positive integer (or a comma list of them)"; exit 2;; esac
    NC=$(( NC + 1 ))
  done
  NSETS=$(echo "${SS[$i]//,/ }" | wc -w)
  [ "$NC" -eq 1 ] || [ "$NC" -eq "$NSETS" ] || { echo "CHUNKS: ${CS[$i]} names $NC chunks for the $NSETS sets ${SS[$i]}"; exit 2; }
done
[ "$NV" -le 4 ] || { echo "at most 4 slots (4 cores each): queue more in one slot as a,b"; exit 2; }
read -r -a WS <<< "${SLOT_WORKERS:-}"
[ "${#WS[@]}" -eq 0 ] || [ "${#WS[@]}" -eq "$NV" ] || { echo "SLOT_WORKERS names ${#WS[@]} workers for $NV variants"; exit 2; }
for i in $(seq 0 $(( NV - 1 ))); do
  WS[$i]=${WS[$i]:--}
  case ${WS[$i]} in
    -) ;;
    [0-9]*/[0-9]*) wi=${WS[$i]%/*}; wn=${WS[$i]#*/}
      case "$wi$wn" in *[!0-9]*) echo "SLOT_WORKERS: ${WS[$i]} is not i/n"; exit 2;; esac
      [ "$wi" -lt "$wn" ] || { echo "SLOT_WORKERS: ${WS[$i]} needs 0 <= i < n"; exit 2; };;
    *) echo "SLOT_WORKERS: ${WS[$i]} is not i/n or -"; exit 2;;
  esac
done
# Seeds (session 43): an entry FOLDER@VERSION seeds only the slots planning that test-set version, a plain FOLDER
# only those of TS_VERSION's (before, any slot: a slot "both@v2_ens_rest" would have been seeded with the chunk-1
# folder of the same variant and set, whose rest it is, and evaluate would have refused it). Each folder must be
# in the tree (slim_tree.sh leaves experiments/results out: `git checkout --` each seed first).
SEEDS=(); declare -A SEEDV
for e in ${SEED_FROM:-}; do
  f=${e%@*}; ver=${TS_VERSION:-v2}; [ "$f" = "$e" ] || ver=${e##*@}
  [ -d "$f" ] || { echo "SEED_FROM: no folder $f in the tree (after slim_tree.sh: git checkout -- $f)"; exit 2; }
  [ -d "data/testsets/$ver" ] || { echo "SEED_FROM: $e names version $ver, but there is no data/testsets/$ver"; exit 2; }
  SEEDS+=("$f"); SEEDV[$f]=$ver
done
declare -A FW FC SEEDOF  # folder -> the workers of the slots that plan it (session 39: two slots on one folder
# planned it twice), its chunk (evaluate refuses a worker whose chunk differs from the folder's), and the seed folder
# that holds it (the first in SEED_FROM's order of the slot's version)
for i in $(seq 0 $(( NV - 1 ))); do
  read -r -a SC <<< "${CS[$i]//,/ }"
  for v in ${VS[$i]//,/ }; do
    j=0
    for s in ${SS[$i]//,/ }; do
      k="${AS[$i]}/$v/$s"; w=${WS[$i]}; c=${SC[$j]:-${SC[0]}}; j=$(( j + 1 ))
      [ -z "${FC[$k]:-}" ] || [ "${FC[$k]}" = "$c" ] || { echo "SLOT_WORKERS: $k is shared in chunks of ${FC[$k]} and $c"; exit 2; }
      FC[$k]=$c
      if [ -n "${FW[$k]:-}" ]; then
        case " ${FW[$k]} $w " in *" - "*) echo "VARIANTS: $k is in two slots (each would plan it; SLOT_WORKERS can split it)"; exit 2;; esac
        case " ${FW[$k]} " in *" $w "*) echo "SLOT_WORKERS: $k has worker $w in two slots"; exit 2;; esac
        for o in ${FW[$k]}; do
          [ "${o#*/}" = "${w#*/}" ] || { echo "SLOT_WORKERS: $k is shared as $o and $w (one n a folder)"; exit 2; }
        done
      fi
      FW[$k]="${FW[$k]:-}${FW[$k]:+ }$w"
      for f in ${SEEDS[@]+"${SEEDS[@]}"}; do
        [ -z "${SEEDOF[$k]:-}" ] && [ "${SEEDV[$f]}" = "${VR[$i]}" ] && [ -d "$f/$v/$s" ] && { SEEDOF[$k]=$f/$v/$s; break; }
      done
    done
  done
done
for k in "${!FW[@]}"; do
  w=${FW[$k]%% *}; [ "$w" = - ] && continue
  [ "$(echo ${FW[$k]} | wc -w)" -eq "${w#*/}" ] || { echo "SLOT_WORKERS: $k has workers ${FW[$k]} of ${w#*/} (its other chunks would not be planned)"; exit 2; }
done
if [ "${VALIDATE_ONLY:-0}" = 1 ]; then
  for k in ${SEEDOF[@]+"${!SEEDOF[@]}"}; do echo "seed $k from ${SEEDOF[$k]}"; done | sort
  echo "arguments valid: $NV slots"; exit 0
fi
export TS_VERSION=${TS_VERSION:-v2}
AB=ablate; [ "$TS_VERSION" = v2 ] || AB=ablate_$TS_VERSION
DATAGEN_CORES=${DATAGEN_CORES:-$(( 4 * NV ))-15}; DATAGEN_WORKERS=${DATAGEN_WORKERS:-$(( 16 - 4 * NV ))}
export DATAGEN_CORES DATAGEN_WORKERS
# A generator a previous call started keeps its cores (session 18: 8 workers on 8-15 from a two-variant call, so a
# later three-variant call's third process shared cores 8-11 with it): say so in logs/parallel.txt.
GEN_BEFORE=$(pgrep -f "data generate" > /dev/null && echo "already running from an earlier call: $(tr '\0' ' ' < /proc/$(pgrep -f -o "data generate")/cmdline | grep -o 'taskset -c [0-9-]*')")
source benchmarks/device/common.sh
source benchmarks/device/start_datagen.sh
M=/tmp/ship_pool; [ -d $M ] || { mkdir -p $M; cp "$MODEL/config.json" "$MODEL/params.npz" $M/; }
for k in ${SEEDOF[@]+"${!SEEDOF[@]}"}; do  # a warm machine's folder (an earlier call's) is newer than its seed: kept
  [ -d "$W/$k" ] || { mkdir -p "$(dirname "$W/$k")"; cp -r "$ROOT/${SEEDOF[$k]}" "$W/$k"; rm -f "$W/$k/.run.lock"; echo "seeded $k from ${SEEDOF[$k]}"; }
done
BUDGET=${BUDGET:-560}; LEFT=$(( BUDGET - 45 - $(elapsed) )); echo "model $M, $NV processes, $LEFT s each"
echo "$NV variants in parallel on one GPU: ${VS[*]} on ${SS[*]}, chunks ${CS[*]}, workers ${WS[*]} (datagen: ${GEN_BEFORE:-${NO_DATAGEN:+off}${NO_DATAGEN:-$DATAGEN_WORKERS workers on $DATAGEN_CORES}})" > $W/logs/parallel.txt
EPIDS=""
for i in $(seq 0 $(( NV - 1 ))); do
  read -r -a Q <<< "${VS[$i]//,/ }"  # the slot's queue
  SOCDIFF_WORKER=${WS[$i]#-} SOCDIFF_IK_DEVICE=${IK_DEVICE:-default} SOCDIFF_CHECK_WORKERS=${CHECK_WORKERS:-0} SOCDIFF_SETS=${SS[$i]} SOCDIFF_SET_S=${SET_S:-$LEFT} SOCDIFF_KERNEL=pallas SOCDIFF_KERNEL_SLICE=${KERNEL_SLICE:-0} SOCDIFF_BUCKET=${OBSTACLE_BUCKET:-48} \
    SOCDIFF_ORDER_BUCKET=16 SOCDIFF_INTERLEAVE=1 XLA_PYTHON_CLIENT_MEM_FRACTION=$(python3 -c "print(round(0.8 / $NV, 3))") \
    taskset -c $(( 4 * i ))-$(( 4 * i + 3 )) timeout $(( LEFT + 15 )) python3 benchmarks/device/eval_sets.py $M $ROOT/data/testsets/${VR[$i]} \
    $W/${AS[$i]} 1800 ${CS[$i]} $LEFT "${Q[@]}" 2>&1 | grep '^{\|limit\|Error\|Traceback' | cut -c1-600 &
  EPIDS="$EPIDS $!"
done
finish_call variants trajectories_s18.npz
