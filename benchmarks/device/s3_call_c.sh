#!/usr/bin/env bash
# Session 3, device call C (#8, #9): the full-recipe model (2,500 steps, 17,659 trajectories) on the
# same 100 `both` problems as the shipped model (the shipping decision), then the paper's ablations and
# baselines on 50 problems spread over `both` (Tables 1-3): unguided, fixed starts, guidance on x_t,
# MPD-style x_t from a fixed start, EDMP-style ensemble; as many as fit. Harvests the data generator.
# Carry: .whl_core .devcarry (models/full inside when the machine is not warm)
[ -d /tmp/site/mujoco ] && SKIP_INSTALL=1
source benchmarks/device/common.sh
W=/tmp/o_c; mkdir -p $W/logs $W/bench
ROOT=$PWD; export PYTHONPATH=$ROOT/.devcarry/src:/tmp/site
cd .devcarry/src
TS=$ROOT/data/testsets/v1; SHIP=$ROOT/socdiff_jax/assets/default_model
FULL=/tmp/models/full; [ -f $FULL/config.json ] || FULL=$ROOT/.devcarry/models/full
KER=$(cat /tmp/kernel_choice 2>/dev/null || echo pallas)
P=$(cut -d' ' -f4 /tmp/o_b/logs/choice.txt 2>/dev/null || echo 4)
echo "kernel $KER chunk $P full $FULL" | tee $W/logs/choice.txt
ev() {  # model out n limit variants...
  local m=$1 o=$2 n=$3 lim=$4; shift 4
  SOCDIFF_SETS=both SOCDIFF_KERNEL=$KER SOCDIFF_BUCKET=8 SOCDIFF_ORDER_BUCKET=8 taskset -c 0-3 timeout $(( lim + 15 )) \
    python3 benchmarks/device/eval_sets.py $m $TS $o $n $P $lim "$@" 2>&1 | grep '^{\|limit\|Error' | cut -c1-400
  echo "eval $o done at $(elapsed) s"; pack > /dev/null
}
[ -f $FULL/config.json ] && ev $FULL $W/eval_full 100 ${FULL_S:-120} dynamic
ev $SHIP $W/eval_ablation 50 $(( 545 - $(elapsed) )) off xt ensemble fixed:64 dynamic@float32 xt:64 fixed:128 fixed:32 fixed:256
source benchmarks/device/harvest_data.sh
pack; echo "total $(elapsed) s"
