#!/usr/bin/env bash
# Session 6, device call C (#10): the FK's and AABBs' 4x4 products as multiply-adds (transforms.small_mm)
# against the full-precision dots they replaced (bench_chain_parts --mm dot), costs only, both kernels, one
# machine. No wheels needed (no MuJoCo in this section); no data generator.
# Carry: .devcarry/src .devcarry/franka_panda .devcarry/COMMIT
SKIP_INSTALL=1
source benchmarks/device/common.sh  # (its import check names mujoco, absent here: this section needs none)
ROOT=$PWD; export PYTHONPATH=$ROOT/.devcarry/src; cd .devcarry/src
TS=$ROOT/data/testsets/v1; MODEL=$ROOT/socdiff_jax/assets/default_model
W=/tmp/o; mkdir -p $W/bench
for m in ${MMS:-small dot}; do
  timeout ${PART_S:-70} python3 benchmarks/bench_chain_parts.py --set $TS/global.h5 --model $MODEL --sections costs \
    --mm $m --out $W/bench/parts_s6_mm_$m.json --tag s6_mm_$m --repeats 3 2>&1 | grep '^{\|Error' | cut -c1-500
done
tar czf "$OUT/results.tgz" -C "$W" bench; echo "total $(( $(date +%s) - T_START )) s"
