"""Global expert: OMPL in joint space, then shortcutting, a cubic spline and a time
parameterisation under the Panda's velocity and acceleration limits, 50 waypoints.

Written against plain callables (`is_valid(q (7,)) -> bool`, `motion_valid(q0, q1, step)`,
`accept(waypoints (50, 7)) -> bool`) so that it runs on a toy validity function as well as
on `socdiff_jax.check.SphereChecker` (search) and `MeshChecker` (final acceptance).
"""
from __future__ import annotations

import dataclasses
import time
from typing import Callable

import numpy as np

from socdiff_jax.data import smoothing
from socdiff_jax.robot import panda

#: Failure reasons, in the order they are tried.
STATUSES = ("ok", "invalid_start", "invalid_goal", "no_plan", "smoothing_collision", "rejected")


@dataclasses.dataclass(frozen=True)
class GlobalExpertConfig:
    """Global expert settings.

    Attributes:
      planner: "rrtconnect" (fast, default) or "bitstar" (asymptotically optimal, uses the whole budget).
      time_limit: OMPL planning budget per problem (s).
      resolution_rad: OMPL state-validity checking step along motions (rad, 2-norm).
      simplify: run OMPL's PathSimplifier (reduceVertices, partialShortcutPath) on the raw plan.
      shortcut_iters: our random shortcutting attempts after OMPL.
      max_step: joint step (rad, inf-norm) at which new straight segments and the spline are checked
        (finer than M-pi-nets' 0.1 rad: with one numba call per segment it is cheap, and a coarser
        check lets splines through corners that the final mesh check then rejects).
      horizon: number of output waypoints.
      limit_margin: distance kept inside the joint limits (rad).
      speed_margin: relative slack on the velocity / acceleration limits.
      densify_tries: retries of the spline through a densified path when it leaves free space.
    """

    planner: str = "rrtconnect"
    time_limit: float = 5.0
    resolution_rad: float = 0.02
    simplify: bool = True
    shortcut_iters: int = 60
    max_step: float = 0.025
    horizon: int = 50
    limit_margin: float = 1e-3
    speed_margin: float = 0.02
    densify_tries: int = 3


@dataclasses.dataclass
class ExpertResult:
    """One expert run.

    Attributes:
      waypoints: (H, 7) float64 trajectory or None when it failed.
      status: one of STATUSES.
      duration: trajectory duration (s) under the time parameterisation (nan on failure).
      goal_index: which goal configuration was reached (-1 on failure).
      times: seconds spent per stage ("plan", "shortcut", "spline", "accept", "total").
    """

    waypoints: np.ndarray | None
    status: str
    duration: float = float("nan")
    goal_index: int = -1
    times: dict = dataclasses.field(default_factory=dict)


def _ompl():
    from ompl import base as ob, geometric as og, util as ou

    ou.setLogLevel(ou.LogLevel.LOG_ERROR)
    return ob, og, ou


def seed_ompl(seed: int) -> None:
    """Seed OMPL's seed generator: planners and samplers created afterwards draw reproducibly."""
    _, _, ou = _ompl()
    # OMPL complains (at error level) when reseeding after its first draw, yet planners
    # made afterwards do follow the new seed (tested): silence the message only.
    ou.setLogLevel(ou.LogLevel.LOG_NONE)
    ou.RNG.setSeed(int(seed) % (2**31 - 2) + 1)
    ou.setLogLevel(ou.LogLevel.LOG_ERROR)


def plan_joint_path(
    start: np.ndarray,
    goals: np.ndarray,
    is_valid: Callable[[np.ndarray], bool],
    cfg: GlobalExpertConfig = GlobalExpertConfig(),
    seed: int | None = None,
) -> tuple[np.ndarray | None, int, float]:
    """OMPL joint-space plan from start (7,) to any of goals (G, 7); reproducible given `seed`
    for RRTConnect (which stops at its first solution; BIT* uses its whole time budget).

    Returns: (path (M, 7) or None, index of the goal reached, simplification-inclusive seconds).
    """
    ob, og, _ = _ompl()
    if seed is not None:
        seed_ompl(seed)
    d = start.shape[0]
    assert goals.ndim == 2 and goals.shape[1] == d, goals.shape
    lo = panda.JOINT_LIMITS[:, 0] + cfg.limit_margin
    hi = panda.JOINT_LIMITS[:, 1] - cfg.limit_margin
    space = ob.RealVectorStateSpace(d)
    bounds = ob.RealVectorBounds(d)
    for i in range(d):
        bounds.setLow(i, float(lo[i]))
        bounds.setHigh(i, float(hi[i]))
    space.setBounds(bounds)
    ss = og.SimpleSetup(space)
    rng_idx = range(d)

    def valid(s) -> bool:
        return bool(is_valid(np.array([s[i] for i in rng_idx])))

    ss.setStateValidityChecker(valid)
    si = ss.getSpaceInformation()
    # OMPL's resolution is a fraction of the space's extent.
    si.setStateValidityCheckingResolution(cfg.resolution_rad / space.getMaximumExtent())
    s0 = space.allocState()
    for i in rng_idx:
        s0[i] = float(start[i])
    ss.setStartState(s0)
    goal = ob.GoalStates(si)
    for g in goals:
        sg = space.allocState()
        for i in rng_idx:
            sg[i] = float(g[i])
        goal.addState(sg)
    ss.setGoal(goal)
    if cfg.planner == "rrtconnect":
        ss.setPlanner(og.RRTConnect(si))
    elif cfg.planner == "bitstar":
        ss.setOptimizationObjective(ob.PathLengthOptimizationObjective(si))
        ss.setPlanner(og.BITstar(si))
    else:
        raise ValueError(f"unknown planner {cfg.planner!r}")
    t0 = time.perf_counter()
    ss.solve(cfg.time_limit)
    if not ss.haveExactSolutionPath():
        return None, -1, time.perf_counter() - t0
    p = ss.getSolutionPath()
    if cfg.simplify:
        # Iteration-bounded (not time-bounded) simplification keeps results reproducible.
        ps = og.PathSimplifier(si)
        ps.reduceVertices(p)
        ps.partialShortcutPath(p)
    path = np.array([[p.getState(k)[i] for i in rng_idx] for k in range(p.getStateCount())])
    gi = int(np.argmin(np.linalg.norm(goals - path[-1], axis=1)))
    path[0], path[-1] = start, goals[gi]  # exact ends (OMPL copies them, this guards float noise)
    return path, gi, time.perf_counter() - t0


def plan_global(
    start: np.ndarray,
    goals: np.ndarray,
    is_valid: Callable[[np.ndarray], bool],
    *,
    motion_valid: Callable[[np.ndarray, np.ndarray, float], bool] | None = None,
    shortcut_valid: Callable[[np.ndarray, np.ndarray, float], bool] | None = None,
    accept: Callable[[np.ndarray], bool] | None = None,
    rng: np.random.Generator | None = None,
    seed: int | None = None,
    cfg: GlobalExpertConfig = GlobalExpertConfig(),
) -> ExpertResult:
    """Global expert for one problem: start (7,), goal configurations (G, 7) -> (H, 7) trajectory.

    Given `seed` (OMPL) and `rng` (our shortcutting), the result is reproducible with RRTConnect.
    `shortcut_valid` (default `motion_valid`) may be a cheaper conservative segment check: a
    shortcut it wrongly refuses only costs path length.
    """
    t_start = time.perf_counter()
    rng = np.random.default_rng(0) if rng is None else rng
    start = np.asarray(start, dtype=np.float64)
    goals = np.atleast_2d(np.asarray(goals, dtype=np.float64))
    assert start.shape == (7,) and goals.shape[1:] == (7,), (start.shape, goals.shape)
    motion_valid = motion_valid or smoothing.motion_valid_from(is_valid)
    times: dict = {}

    def done(status, wp=None, duration=float("nan"), gi=-1):
        times["total"] = time.perf_counter() - t_start
        return ExpertResult(wp, status, duration, gi, times)

    if not is_valid(start):
        return done("invalid_start")
    ok_goal = np.array([bool(is_valid(g)) for g in goals])
    if not ok_goal.any():
        return done("invalid_goal")
    goal_ids = np.flatnonzero(ok_goal)
    path, gi, times["plan"] = plan_joint_path(start, goals[goal_ids], is_valid, cfg, seed)
    if path is None:
        return done("no_plan")
    gi = int(goal_ids[gi])

    t0 = time.perf_counter()
    path = smoothing.shortcut(path, shortcut_valid or motion_valid, rng, iters=cfg.shortcut_iters, max_step=cfg.max_step)
    times["shortcut"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    waypoints, fallback = None, False
    for k in range(cfg.densify_tries + 2):
        if k <= cfg.densify_tries:
            # Denser vertices pull the spline onto the checked polyline, at the cost of speed.
            trial = path if k == 0 else smoothing.densify(path, 0.5 / 2 ** (k - 1))
            wp, duration = smoothing.time_parameterize(
                trial, panda.VELOCITY_LIMITS, panda.ACCELERATION_LIMITS,
                horizon=cfg.horizon, margin=cfg.speed_margin,
            )
        else:
            # Last resort: follow the checked polyline exactly, stopping at its vertices.
            wp, duration = smoothing.stop_and_go(
                path, panda.VELOCITY_LIMITS, panda.ACCELERATION_LIMITS, horizon=cfg.horizon, margin=cfg.speed_margin,
            )
            fallback = True
        lo, hi = panda.JOINT_LIMITS[:, 0], panda.JOINT_LIMITS[:, 1]
        if np.all(wp >= lo) and np.all(wp <= hi) and smoothing.path_valid(wp, motion_valid, cfg.max_step):
            waypoints = wp
            break
    times["spline"] = time.perf_counter() - t0
    if waypoints is None:
        return done("smoothing_collision")
    if accept is not None:
        t0 = time.perf_counter()
        ok = bool(accept(waypoints))
        times["accept"] = time.perf_counter() - t0
        if not ok:
            return done("rejected")
    times["stop_and_go"] = float(fallback)
    return done("ok", waypoints, duration, gi)
