#!/usr/bin/env bash
# A second try where the default failed, read from whole-set runs of other settings already committed (session 39):
# each run's records on the default's planner failures are what a retry at its settings would have planned, with
# that run's keys. Chunks of 8 give other keys than the default's chunks of 1 (the steps, w / 4 and MPD-style rows,
# and x_t and fixed 32 on Global and Hybrid); x_t and fixed 32 on Both ran in chunks of 1, so their retries start
# from the default's own noise (the same key). Run from the repository root.
set -euo pipefail
R=experiments/results
PY=${PYTHON:-python}
JAX_PLATFORMS=cpu $PY experiments/retry_success.py --partial \
  --ref "$R/eval_h200_s20_v2_20261223/dynamic+rad~w=0.008333" \
  --retry "32 steps, w (chunks of 8)=$R/steps_h200_s30_v2_20261224/dynamic+rad+steps:32~w=0.008333~gamma=0.4305~epsilon_rel=0.04" \
  --retry "64 steps, w (chunks of 8)=$R/steps_h200_s30_v2_20261224/dynamic+rad+steps:64~w=0.008333~gamma=0.6561~epsilon_rel=0.02" \
  --retry "w / 4 (chunks of 8)=$R/w_quarter_h200_s37_v2_20261225/dynamic+rad~w=0.002083" \
  --retry "x_t=$R/ablate_h200_s22_v2_20261223/xt+rad+w:0.008333" \
  --retry "x_t=$R/ablate_h200_s29_v2_20261224/xt+rad+w:0.008333" \
  --retry "x_t=$R/ablate_h100_s27_v2_20261224/xt+rad+w:0.008333" \
  --retry "fixed 32=$R/ablate_h200_s22_v2_20261223/fixed:32+rad+w:0.008333" \
  --retry "fixed 32=$R/ablate_h200_s29_v2_20261224/fixed:32+rad+w:0.008333" \
  --retry "fixed 32=$R/ablate_h100_s27_v2_20261224/fixed:32+rad+w:0.008333" \
  --retry "MPD-style=$R/mpd_h200_s37_v2_20261225/xt:64+guide:1+rad~w=0.1" \
  --out $R/retry_from_records_v2_s39
