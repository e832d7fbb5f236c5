"""The experts on a `ProblemSpec` (the interface named in docs/dev/interfaces.md)."""
from __future__ import annotations

import numpy as np

from socdiff_jax.data.global_expert import GlobalExpertConfig, plan_global
from socdiff_jax.data.hybrid_expert import HybridExpertConfig, plan_hybrid


def _validity(checker):
    if hasattr(checker, "config_valid"):
        return checker.config_valid
    return lambda q: bool(checker.configs_valid(np.asarray(q)[None])[0])


def global_expert(spec, checker, rng: np.random.Generator, *, mesh_checker=None,
                  cfg: GlobalExpertConfig = GlobalExpertConfig()):
    """Global expert on a ProblemSpec with goal_q: (waypoints (50, 7) | None, info dict).

    `checker` needs config_valid(q) or configs_valid(qs), optionally motion_valid(q0, q1, step);
    `mesh_checker` (a MeshChecker) gives the final acceptance check when passed.
    """
    if spec.goal_q is None:
        return None, {"status": "no_goal_q"}
    accept = None
    if mesh_checker is not None:
        accept = lambda wp: mesh_checker.check_trajectory(wp, stop_at_first=True).valid  # noqa: E731
    res = plan_global(spec.start, np.atleast_2d(spec.goal_q), _validity(checker),
                      motion_valid=getattr(checker, "motion_valid", None), accept=accept, rng=rng,
                      seed=int(rng.integers(1, 2**31 - 2)), cfg=cfg)
    return res.waypoints, {"status": res.status, "duration": res.duration, "times": res.times}


def hybrid_expert(spec, checker, *, mesh_checker=None, cfg: HybridExpertConfig = HybridExpertConfig()):
    """Hybrid expert on a ProblemSpec: (waypoints (50, 7) | None, info with the revised goal pose)."""
    accept = None
    if mesh_checker is not None:
        accept = lambda wp: mesh_checker.check_trajectory(wp, stop_at_first=True).valid  # noqa: E731
    res = plan_hybrid(spec.start, spec.goal_position, spec.goal_quat_wxyz, _validity(checker),
                      motion_valid=getattr(checker, "motion_valid", None), accept=accept, cfg=cfg)
    return res.waypoints, {"status": res.status, "revised_goal_position": res.revised_goal_position,
                           "revised_goal_quat": res.revised_goal_quat, "final_miss": res.final_miss,
                           "times": res.times}
