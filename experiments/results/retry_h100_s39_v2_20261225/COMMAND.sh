#!/usr/bin/env bash
# A second try where the default failed, measured (session 39, H100): the default's planner failures on v2
# (data/testsets/v2_retry/, experiments/retry_subset.py: 122 Global, 59 Both, 62 Hybrid) planned again in chunks of 8
# (keys other than the default's chunks of 1) by the default's own chain (a second sample), at w / 4, and by the
# 32-step chain at w; beside them the committed whole-set 32-step run's records of the same problems (another draw).
# Run from the repository root.
set -euo pipefail
R=experiments/results
F=$R/retry_h100_s39_v2_20261225
PY=${PYTHON:-python}
JAX_PLATFORMS=cpu $PY experiments/retry_success.py \
  --ref "$R/eval_h200_s20_v2_20261223/dynamic+rad~w=0.008333" \
  --retry "w, fresh key=$F/dynamic+rad~w=0.008333" \
  --retry "w / 4=$F/dynamic+rad~w=0.002083" \
  --retry "32 steps, w=$F/dynamic+rad+steps:32~w=0.008333~gamma=0.4305~epsilon_rel=0.04" \
  --retry "32 steps, w (whole-set run, H200)=$R/steps_h200_s30_v2_20261224/dynamic+rad+steps:32~w=0.008333~gamma=0.4305~epsilon_rel=0.04" \
  --out $F
