"""Shortcutting, spline smoothing and time parameterisation of joint-space paths (numpy).

Shapes: M path vertices, D = 7 joints, H = 50 output waypoints.
Validity is passed in as plain callables so that the same code runs on a toy
checker in tests and on `socdiff_jax.check.SphereChecker` in generation.
"""
from __future__ import annotations

from typing import Callable

import numpy as np
from scipy.interpolate import CubicSpline

IsValid = Callable[[np.ndarray], bool]
MotionValid = Callable[[np.ndarray, np.ndarray, float], bool]


def motion_valid_from(is_valid: IsValid) -> MotionValid:
    """Segment check by interpolation: every point at most `max_step` rad (inf-norm) apart."""

    def motion_valid(q0: np.ndarray, q1: np.ndarray, max_step: float) -> bool:
        n = max(1, int(np.ceil(np.max(np.abs(q1 - q0)) / max_step)))
        for s in np.linspace(0.0, 1.0, n + 1)[1:]:
            if not is_valid(q0 + s * (q1 - q0)):
                return False
        return True

    return motion_valid


def path_valid(path: np.ndarray, motion_valid: MotionValid, max_step: float) -> bool:
    """True when every segment of a (M, D) polyline passes `motion_valid`."""
    return all(motion_valid(path[i], path[i + 1], max_step) for i in range(len(path) - 1))


def shortcut(
    path: np.ndarray,
    motion_valid: MotionValid,
    rng: np.random.Generator,
    *,
    iters: int = 100,
    max_step: float = 0.1,
) -> np.ndarray:
    """Random shortcutting of a (M, D) polyline: join two random points on it by a checked straight line."""
    path = np.asarray(path, dtype=np.float64)
    assert path.ndim == 2, path.shape
    for _ in range(iters):
        if len(path) < 3:
            break
        # Points anywhere on the polyline (not only vertices) shorten corners too.
        seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
        cum = np.concatenate([[0.0], np.cumsum(seg)])
        if cum[-1] < 1e-9:
            break
        a, b = np.sort(rng.uniform(0.0, cum[-1], size=2))
        ia = min(int(np.searchsorted(cum, a, side="right")) - 1, len(seg) - 1)
        ib = min(int(np.searchsorted(cum, b, side="right")) - 1, len(seg) - 1)
        if ia == ib:
            continue
        qa = path[ia] + (a - cum[ia]) / max(seg[ia], 1e-12) * (path[ia + 1] - path[ia])
        qb = path[ib] + (b - cum[ib]) / max(seg[ib], 1e-12) * (path[ib + 1] - path[ib])
        if np.linalg.norm(qb - qa) >= b - a - 1e-9:
            continue
        if motion_valid(qa, qb, max_step):
            path = np.concatenate([path[: ia + 1], qa[None], qb[None], path[ib + 1 :]])
    return _drop_duplicates(path)


def _drop_duplicates(path: np.ndarray, tol: float = 1e-6) -> np.ndarray:
    keep = np.concatenate([[True], np.linalg.norm(np.diff(path, axis=0), axis=1) > tol])
    out = path[keep]
    if len(out) == 1:  # start == goal: keep both ends so that a spline exists
        out = np.stack([path[0], path[-1]])
    out[-1] = path[-1]
    return out


def densify(path: np.ndarray, max_len: float) -> np.ndarray:
    """Insert vertices so that no segment of a (M, D) polyline is longer than `max_len` (2-norm)."""
    out = [path[0]]
    for q0, q1 in zip(path[:-1], path[1:]):
        n = max(1, int(np.ceil(np.linalg.norm(q1 - q0) / max_len)))
        for s in np.linspace(0.0, 1.0, n + 1)[1:]:
            out.append(q0 + s * (q1 - q0))
    return np.stack(out)


def _max_abs_derivatives(spline: CubicSpline) -> tuple[np.ndarray, np.ndarray]:
    """Exact per-joint max |q'| and |q''| of a cubic spline in its own parameter, (D,) each."""
    c = spline.c  # (4, m, D): c0 x^3 + c1 x^2 + c2 x + c3 on local x in [0, h]
    h = np.diff(spline.x)[:, None]  # (m, 1)
    a, b, cc = c[0], c[1], c[2]
    d1 = lambda x: 3 * a * x**2 + 2 * b * x + cc  # noqa: E731
    d2 = lambda x: 6 * a * x + 2 * b  # noqa: E731
    # q' is quadratic per segment: its extremes lie at the ends or where q'' = 0.
    with np.errstate(divide="ignore", invalid="ignore"):
        xs = np.where(np.abs(a) > 1e-300, -b / (3 * a), 0.0)
    xs = np.clip(np.nan_to_num(xs), 0.0, h)
    vmax = np.max(np.abs(np.stack([d1(0.0 * h), d1(h), d1(xs)])), axis=(0, 1))
    # q'' is linear per segment: its extremes lie at the ends.
    amax = np.max(np.abs(np.stack([d2(0.0 * h), d2(h)])), axis=(0, 1))
    return vmax, amax


def time_parameterize(
    path: np.ndarray,
    velocity_limits: np.ndarray,
    acceleration_limits: np.ndarray,
    *,
    horizon: int = 50,
    margin: float = 0.02,
) -> tuple[np.ndarray, float]:
    """Cubic spline (zero end velocities) through a (M, D) polyline, slowed uniformly until joint
    velocity and acceleration limits hold, sampled at `horizon` equally spaced times.

    Returns:
      waypoints: (horizon, D) float64, waypoints[0] == path[0], waypoints[-1] == path[-1].
      duration: seconds from the first to the last waypoint.
    """
    path = _drop_duplicates(np.asarray(path, dtype=np.float64))
    assert path.ndim == 2 and path.shape[1] == len(velocity_limits), path.shape
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    total = float(np.sum(seg))
    if total < 1e-9:
        return np.repeat(path[:1], horizon, axis=0), 0.0
    # Chord-length parameter u in [0, 1]: keeps the spline close to the polyline.
    u = np.concatenate([[0.0], np.cumsum(seg)]) / total
    spline = CubicSpline(u, path, axis=0, bc_type="clamped")
    vmax, amax = _max_abs_derivatives(spline)
    # With t = T u: dq/dt = q'(u) / T and d2q/dt2 = q''(u) / T^2.
    duration = max(np.max(vmax / velocity_limits), np.sqrt(np.max(amax / acceleration_limits)))
    duration = float(duration) * (1.0 + margin)
    waypoints = spline(np.linspace(0.0, 1.0, horizon))
    waypoints[0], waypoints[-1] = path[0], path[-1]
    return waypoints, duration


def finite_difference_limits(waypoints: np.ndarray, duration: float) -> tuple[np.ndarray, np.ndarray]:
    """Per-joint max |velocity| and |acceleration| of (H, D) waypoints by finite differences, (D,) each."""
    dt = duration / (len(waypoints) - 1)
    vel = np.diff(waypoints, axis=0) / dt
    acc = np.diff(waypoints, n=2, axis=0) / dt**2
    return np.max(np.abs(vel), axis=0), np.max(np.abs(acc), axis=0)


def stop_and_go(
    path: np.ndarray,
    velocity_limits: np.ndarray,
    acceleration_limits: np.ndarray,
    *,
    horizon: int = 50,
    margin: float = 0.02,
) -> tuple[np.ndarray, float]:
    """Time-optimal synchronised trapezoidal profile along each straight segment of a (M, D)
    polyline, stopping at every vertex (the path is followed exactly), sampled at `horizon`
    equally spaced times. The fallback when a spline leaves the checked polyline.

    Returns: (waypoints (horizon, D), duration s).
    """
    path = _drop_duplicates(np.asarray(path, dtype=np.float64))
    vl, al = velocity_limits / (1 + margin), acceleration_limits / (1 + margin)
    seg_t, seg_prof = [], []
    for q0, q1 in zip(path[:-1], path[1:]):
        d = np.abs(q1 - q0)
        # Along s in [0, 1] the joint-wise limits become one speed and one acceleration bound.
        with np.errstate(divide="ignore"):
            sv, sa = np.min(vl / d), np.min(al / d)
        t_acc = sv / sa
        if sa * t_acc**2 >= 1.0:  # triangle: never reaches sv
            t_acc = np.sqrt(1.0 / sa)
            seg_t.append(2 * t_acc)
            seg_prof.append((sa, t_acc, 0.0))
        else:
            t_cruise = (1.0 - sa * t_acc**2) / sv
            seg_t.append(2 * t_acc + t_cruise)
            seg_prof.append((sa, t_acc, t_cruise))
    if not seg_t:
        return np.repeat(path[:1], horizon, axis=0), 0.0
    starts = np.concatenate([[0.0], np.cumsum(seg_t)])
    duration = float(starts[-1])
    out = np.empty((horizon, path.shape[1]))
    for k, t in enumerate(np.linspace(0.0, duration, horizon)):
        i = min(int(np.searchsorted(starts, t, side="right")) - 1, len(seg_t) - 1)
        sa, ta, tc = seg_prof[i]
        tau = min(t - starts[i], seg_t[i])
        if tau <= ta:
            s = 0.5 * sa * tau**2
        elif tau <= ta + tc:
            s = 0.5 * sa * ta**2 + sa * ta * (tau - ta)
        else:
            r = seg_t[i] - tau
            s = 1.0 - 0.5 * sa * r**2
        out[k] = path[i] + min(max(s, 0.0), 1.0) * (path[i + 1] - path[i])
    out[0], out[-1] = path[0], path[-1]
    return out, duration
