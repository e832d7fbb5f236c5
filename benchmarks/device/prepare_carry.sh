#!/usr/bin/env bash
# Build everything a device call carries, in a fresh checkout (none of it is tracked):
#   .whl_lite/            cp312 wheels of mujoco, mujoco-mjx (slimmed by slim_wheels.sh) and trimesh (~10 MiB)
#   .whl_ompl/            ompl's cp312 wheel (4.4 MiB): carry it only for calls that generate expert data
#   .devcarry/franka_panda pybullet_data's Panda URDF and collision meshes (SOCDIFF_PANDA_DIR on the device)
#   .devcarry/src, COMMIT  the committed HEAD's code (snapshot.sh)
#   .devdata/, .devcarry/jcc/  harvests and compilation caches kept in main's history (restore_archive.sh)
#   .devcarry/refail/      the default's evaluation less its failures, for re-planning them (replan_failures.py)
# and print the carry's size. Needs the venv (PYTHON, default /work/venv/bin/python) with pybullet and wheel.
# Usage (here): bash benchmarks/device/prepare_carry.sh
set -euo pipefail
cd "$(git rev-parse --show-toplevel)"
py=${PYTHON:-/work/venv/bin/python}
if [ ! -d .whl_lite ] || [ -z "$(ls .whl_lite/*.whl 2>/dev/null)" ]; then
  tmp=$(mktemp -d)
  "$py" -m pip download -q --only-binary=:all: --no-deps --python-version 3.12 --platform manylinux_2_28_x86_64 \
    --platform manylinux_2_17_x86_64 --platform manylinux2014_x86_64 -d "$tmp" \
    mujoco==3.17.0 mujoco-mjx==3.17.0 ompl==2.0.1 trimesh==5.2.5
  PYTHON=$py bash benchmarks/device/slim_wheels.sh "$tmp" .whl_lite
  rm -rf "$tmp"
fi
# ompl's wheel (4.4 MiB) only serves the expert data generator: it goes in .whl_ompl/, carried only by calls that
# generate data (common.sh installs .whl*/*.whl), so that evaluation calls have room for the compilation cache
mkdir -p .whl_ompl
for w in .whl_lite/ompl-*.whl; do [ -f "$w" ] && mv "$w" .whl_ompl/; done
if [ ! -f .devcarry/franka_panda/panda.urdf ]; then
  src=$("$py" -c "import pybullet_data, os; print(os.path.join(pybullet_data.getDataPath(), 'franka_panda'))")
  mkdir -p .devcarry/franka_panda/meshes
  cp "$src/panda.urdf" "$src/LICENSE.txt" .devcarry/franka_panda/
  cp -r "$src/meshes/collision" .devcarry/franka_panda/meshes/
fi
bash benchmarks/device/restore_archive.sh
# the default's evaluation without its failed problems (experiments/replan_failures.py seed, about 1 MiB): a call
# resuming it (SLICE_FROM=.devcarry/refail/<variant>) re-plans only the failed and unfinished problems, with the
# same keys, and their records carry the waypoint-only verdicts (NEXT.md, session 22)
rm -rf .devcarry/refail
JAX_PLATFORMS=cpu "$py" experiments/replan_failures.py seed "experiments/results/eval_h200_s20_v2_20261223/dynamic+rad~w=0.008333" \
  ".devcarry/refail/dynamic+rad~w=0.008333"
bash benchmarks/device/snapshot.sh
tracked=$(git ls-files -z | xargs -0 stat -c %s | awk "{s += \$1} END {print s}")
echo "carry: tree $(( tracked / 1048576 )) MiB + $(du -sm .whl_lite | cut -f1) (.whl_lite) + $(du -sm .devcarry | cut -f1) (.devcarry) MiB of 64 (+ $(du -sm .whl_ompl | cut -f1) with .whl_ompl)"
total=$(( tracked / 1048576 + $(du -sm .whl_lite | cut -f1) + $(du -sm .devcarry | cut -f1) ))
if [ "$total" -gt 60 ]; then
  echo "that is about $total MiB: over the carry's 64 with the run's own files. Before the call: bash benchmarks/device/slim_tree.sh"
  echo "(then git checkout -- experiments/results/<folder> for each SEED_FROM folder; after it: slim_tree.sh restore)"
fi
