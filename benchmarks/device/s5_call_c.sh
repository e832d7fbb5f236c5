#!/usr/bin/env bash
# Session 5, device call C (#4): MJX mesh collision on K x H = 500 x 50 configurations, simplified hulls then the
# full meshes (benchmarks/bench_check.py --mjx-only: compile, run, agreement with MuJoCo on the CPU), then the
# data harvest. On a warm machine carry only .whl_mjx .devcarry/src .devcarry/franka_panda .devcarry/COMMIT
# (the core wheels are in /tmp/site already); on a fresh one add .whl_core.
[ -d /tmp/site/mujoco ] && SKIP_INSTALL=1
source benchmarks/device/common.sh
[ -d /tmp/site/mujoco/mjx ] || [ -d /tmp/site/mujoco_mjx ] || python3 -m pip install -q --no-index --no-deps --no-compile \
  --no-cache-dir --upgrade --target /tmp/site .whl_mjx/*.whl || echo "mjx wheels failed"
source benchmarks/device/start_datagen.sh
taskset -c 0-3 timeout ${MJX_S:-330} python3 benchmarks/bench_check.py --mjx-only --out $W/bench > $W/logs/mjx.log 2>&1
tail -c 2500 $W/logs/mjx.log; echo; echo "mjx done at $(elapsed) s"; pack > /dev/null
HARVEST_NAME=trajectories_s5_f16.npz; source benchmarks/device/harvest_data.sh
pack; echo "total $(elapsed) s"
