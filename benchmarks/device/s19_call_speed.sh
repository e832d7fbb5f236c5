#!/usr/bin/env bash
# Device call "speed" (#10, written in session 19; NOTES rows 16-17). Two questions, each answered in one process:
# 1. The guided step's costs (value + gradient, K = 500, bench_chain_parts.py) at obstacle buckets 16 and 48 (BUCKETS),
#    for three forms of the Pallas kernel: as it is (`pallas`: the loop visits the 12 real guides, one block of
#    obstacle columns padded to a power of two, so 48 costs 64 columns), as it was before session 19
#    (`pallas_padded`: 16 guide passes) and with the columns in slices of 16 (`pallas_s16`:
#    CostConfig.kernel_slice = 16, 48 columns at 48), and XLA's path (unpadded; the ensemble's gradient takes it). One
#    process a bucket, one after another, the same problem.
# 2. Whole plans of the default planner at buckets 16 and 48 on the same problems (bucket_agreement.py, scenes of
#    at most 16 boxes, so one program a bucket): are the candidates the same bits, and what does the bucket cost?
#    With slices of 16 (KERNEL_SLICES, default "16"), which should give the same bits at both buckets (they did on
#    the CPU in Pallas's interpreter); "0 16" adds the kernel as it is (about 170 s more: two compiles).
# About 550 s cold: BUCKETS="" or KERNEL_SLICES="" skips a part (e.g. to split it over two calls).
# Carry: .whl_lite .devcarry/src .devcarry/franka_panda .devcarry/COMMIT (.devcarry/jcc if a call follows)
[ -d /tmp/site/trimesh ] && SKIP_INSTALL=1
source benchmarks/device/common.sh
NO_DATAGEN=${NO_DATAGEN:-1}  # timings: no generator beside them
source benchmarks/device/start_datagen.sh
for b in ${BUCKETS-16 48}; do
  taskset -c 0-3 timeout ${PART_S:-170} python3 benchmarks/bench_chain_parts.py --set $TS/global.h5 --model $MODEL \
    --sections costs --kernels pallas,pallas_padded,pallas_s16,xla --bucket $b --repeats 3 \
    --out $W/bench/parts_s19_b$b.json --tag s19_b$b 2>&1 | grep '^{\|Error' | cut -c1-900
  echo "parts bucket $b done at $(elapsed) s"; pack > /dev/null
done
for s in ${KERNEL_SLICES-16}; do
  taskset -c 0-3 timeout ${AGREE_S:-200} python3 benchmarks/bucket_agreement.py --set $TS/global.h5 --model $MODEL \
    --n ${AGREE_N:-4} --buckets 16,48 --kernel pallas --kernel-slice $s \
    --out $W/bench/bucket_agreement_s19_slice$s.json 2>&1 | grep '^{"identical\|Error\|^->' | cut -c1-600
  echo "bucket agreement (slice $s) done at $(elapsed) s"; pack > /dev/null
done
pack; echo "total $(elapsed) s"
