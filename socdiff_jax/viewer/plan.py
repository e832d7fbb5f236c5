"""Plan a problem and keep all K candidates (`PlanResult.candidates`)."""
from __future__ import annotations

import numpy as np


def plan_with_candidates(planner, spec, key) -> tuple:
    """`planner.plan(spec, key)` and the K candidate trajectories (K, H, 7) it chose from."""
    result = planner.plan(spec, key)
    cands = np.asarray(result.candidates, np.float64)
    K = np.asarray(result.costs).shape[0]
    assert cands.ndim == 3 and cands.shape[0] == K and cands.shape[2] == 7, (cands.shape, K)
    return result, cands
