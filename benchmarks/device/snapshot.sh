#!/usr/bin/env bash
# Rebuild .devcarry/src from the committed HEAD (code only: no model weights, data or results),
# so a device call runs exactly a commit while the work tree keeps changing.
# Usage (here, before a device call): bash benchmarks/device/snapshot.sh
set -euo pipefail
cd "$(git rev-parse --show-toplevel)"
rm -rf .devcarry/src && mkdir -p .devcarry/src
git archive HEAD socdiff_jax benchmarks examples ':(glob)experiments/*.py' pyproject.toml \
  ':(exclude)socdiff_jax/assets' ':(exclude)benchmarks/results' | tar x -C .devcarry/src
git rev-parse --short HEAD > .devcarry/COMMIT
du -sh .devcarry/src
