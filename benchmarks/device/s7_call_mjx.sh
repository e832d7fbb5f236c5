#!/usr/bin/env bash
# Device call "MJX" (#4): MJX mesh collision on K x H = 500 x 50, timed stage by stage (trace and lower, compile,
# run; each printed and saved as it ends). Session 5's call printed nothing in 220 s on a 20-cuboid, 5-cylinder
# scene (cylinders are 40-vertex prisms in MJX: mesh-mesh colliders), so the first scene here has cuboids only
# (device_facts.md: full meshes + 20 boxes compiled in 89 s), then the cylinders if time is left.
# Variants (HULLS): simplified:none first (robot vs obstacles only: 9 collision functions, the surest to compile),
# then simplified:touching (27: the self pairs that ever touch too; mujoco_model.NEVER_TOUCHING_SELF_PAIRS).
# Carry: .whl_slim .devcarry/src .devcarry/franka_panda .devcarry/COMMIT (.whl_slim: mujoco + mujoco_mjx + trimesh)
[ -d /tmp/site/mujoco ] && SKIP_INSTALL=1
source benchmarks/device/common.sh
ROOT=$PWD; export PYTHONPATH=$ROOT/.devcarry/src:/tmp/site; cd .devcarry/src
for sc in ${SCENES:-20,0 20,5}; do
  [ $(elapsed) -gt ${MJX_AFTER:-330} ] && { echo "no time for $sc"; continue; }
  taskset -c 0-7 timeout ${MJX_S:-300} python3 benchmarks/bench_check.py --mjx-only --mjx-scene $sc \
    --mjx-variants ${HULLS:-simplified:none,simplified:touching} --out $W/bench/mjx_${sc/,/_} > $W/logs/mjx_${sc/,/_}.log 2>&1
  grep '^mjx' $W/logs/mjx_${sc/,/_}.log; tail -c 400 $W/logs/mjx_${sc/,/_}.log; echo "scene $sc done at $(elapsed) s"; pack > /dev/null
done
pack; echo "total $(elapsed) s"
