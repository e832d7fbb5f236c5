#!/usr/bin/env bash
# Session 6, device call C (#10): the FK's and AABBs' 4x4 products as multiply-adds (transforms.small_mm) and
# the AABBs' closed-form gradient (geometry._aabbs_bwd) against the dots and autodiff transpose they replaced
# (bench_chain_parts --mm dot --aabb-grad autodiff), costs only, both kernels, one machine. No wheels needed (no MuJoCo in this section); no data generator.
# Carry: .devcarry/src .devcarry/franka_panda .devcarry/COMMIT
SKIP_INSTALL=1
source benchmarks/device/common.sh  # (its import check names mujoco, absent here: this section needs none)
ROOT=$PWD; export PYTHONPATH=$ROOT/.devcarry/src; cd .devcarry/src
TS=$ROOT/data/testsets/v1; MODEL=$ROOT/socdiff_jax/assets/default_model
W=/tmp/o; mkdir -p $W/bench
# variants: the code before session 6 (dots, autodiff's FK transpose), multiply-adds alone, and the code now
for v in ${VARIANTS:-dot:autodiff small:autodiff small:closed}; do
  m=${v%%:*}; g=${v##*:}
  timeout ${PART_S:-70} python3 benchmarks/bench_chain_parts.py --set $TS/global.h5 --model $MODEL --sections costs \
    --mm $m --aabb-grad $g --out $W/bench/parts_s6_${m}_$g.json --tag s6_${m}_$g --repeats 3 2>&1 | grep '^{\|Error' | cut -c1-500
done
tar czf "$OUT/results.tgz" -C "$W" bench; echo "total $(( $(date +%s) - T_START )) s"
