#!/usr/bin/env bash
# Pack this machine's expert data for a device call: merge the finished shards of a local
# `socdiff data generate` run, re-check every stored solution against its own obstacles
# (`socdiff data verify --clean` clears the failures), keep the solved ones in the compact archive.
# Usage: bash benchmarks/device/pack_local_data.sh [RUN_DIR=runs/localdata] [DEST=.devdata/local_f16.npz]
set -eu
RUN=${1:-runs/localdata}; DEST=${2:-.devdata/local_f16.npz}; TMP=$(mktemp -d)
PY=${PY:-python3}
$PY -m socdiff_jax data merge --out "$RUN" --dest "$TMP/merged.h5"
$PY -m socdiff_jax data verify "$TMP/merged.h5" --clean "$TMP/clean.h5" --report "$TMP/verify.json" || true
$PY "$(dirname "$0")/pack_solutions.py" "$TMP/clean.h5" "$DEST"
rm -rf "$TMP"
