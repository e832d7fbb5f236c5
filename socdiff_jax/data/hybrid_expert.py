"""Hybrid (local) expert, a simplified stand-in for M-pi-nets' (SE(3) AIT* for the floating
gripper + Geometric Fabrics): a straight-line / slerp end-effector path from the start pose
to the target pose, tracked by damped-least-squares IK with a null-space pull toward the
start configuration, resampled to 50 waypoints, then M-pi-nets' rejection rules (5 cm final
miss, max |third difference| > 0.15, collision, joint limits) and hindsight goal revision
(goal := right_gripper pose of the last configuration).

Missing against M-pi-nets: no gripper-level planner around obstacles and no collision
repulsion in the follower, so it solves only problems whose straight end-effector path is
free (it rejects, never stores, a colliding one).
"""
from __future__ import annotations

import dataclasses
import time
from typing import Callable

import numpy as np

from socdiff_jax.robot import panda

STATUSES = ("ok", "invalid_start", "collision", "miss", "jerk", "limits", "rejected")


@dataclasses.dataclass(frozen=True)
class HybridExpertConfig:
    """Hybrid expert settings.

    Attributes:
      position_step: end-effector path step (m).
      rotation_step: end-effector path step (rad).
      iters_per_step: DLS iterations per path target.
      damping: DLS damping lambda.
      null_gain: gain of the null-space pull toward the start configuration.
      max_joint_step: per-iteration joint step cap (rad, inf-norm).
      horizon: output waypoints.
      miss_tolerance: final position miss allowed (m), M-pi-nets 0.05.
      jerk_limit: max |third difference| of the waypoints (rad), M-pi-nets 0.15.
      check_step: joint step at which the tracked path is collision-checked (rad).
    """

    position_step: float = 0.01
    rotation_step: float = 0.05
    iters_per_step: int = 2
    damping: float = 0.05
    null_gain: float = 0.05
    max_joint_step: float = 0.1
    horizon: int = 50
    miss_tolerance: float = 0.05
    jerk_limit: float = 0.15
    check_step: float = 0.025


@dataclasses.dataclass
class HybridResult:
    """One hybrid expert run.

    Attributes:
      waypoints: (H, 7) or None.
      status: one of STATUSES.
      revised_goal_position: (3,) right_gripper position of the last configuration (or None).
      revised_goal_quat: (4,) wxyz orientation of it (or None).
      final_miss: distance (m) from the last configuration's gripper to the original target.
      times: seconds per stage.
    """

    waypoints: np.ndarray | None
    status: str
    revised_goal_position: np.ndarray | None = None
    revised_goal_quat: np.ndarray | None = None
    final_miss: float = float("nan")
    times: dict = dataclasses.field(default_factory=dict)


def _gripper_T(qs: np.ndarray) -> np.ndarray:
    """(N, 7) -> right_gripper T_world (N, 4, 4)."""
    from socdiff_jax.scene.io import forward_kinematics_np

    return forward_kinematics_np(qs)[:, panda.FRAME_INDEX["right_gripper"]]


def _rotvec(R: np.ndarray) -> np.ndarray:
    """Rotation vector (3,) of a rotation matrix (3, 3)."""
    c = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    angle = np.arccos(c)
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if angle < 1e-6:
        return 0.5 * w
    if angle > NEAR_PI:
        return _rotvec_near_pi(R, c, w)
    return angle / (2.0 * np.sin(angle)) * w


#: Above this angle (rad) `_rotvec` takes the turn's angle from atan2 and its axis from the symmetric part.
NEAR_PI = 3.0


def _rotvec_near_pi(R: np.ndarray, c: float, w: np.ndarray) -> np.ndarray:
    """`_rotvec` for turns within about 0.14 rad of pi, where arccos of the trace is ill-conditioned: the FK's
    rotations are orthonormal only to about 1e-8, so arccos said pi - 2e-4 for a turn of pi, and the general
    formula then gave a vector of about 1e-3 rad. The angle is atan2(|w| / 2, c) (|w| / 2 = sin(angle) for a
    true rotation), the axis k from the symmetric part, (R + R^T) / 2 = c I + (1 - c) k k^T, which holds no
    sin(angle) K term, with the sense the antisymmetric part w = 2 sin(angle) k gives."""
    angle = float(np.arctan2(0.5 * np.linalg.norm(w), c))
    M = ((R + R.T) / 2.0 - c * np.eye(3)) / max(1.0 - c, 1e-12)  # k k^T
    i = int(np.argmax(np.diag(M)))
    axis = M[:, i] / np.sqrt(max(M[i, i], 1e-12))
    axis = axis / max(np.linalg.norm(axis), 1e-12)
    if float(axis @ w) < 0.0:
        axis = -axis
    return angle * axis


def _axis_angle(v: np.ndarray) -> np.ndarray:
    a = np.linalg.norm(v)
    if a < 1e-12:
        return np.eye(3)
    k = v / a
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(a) * K + (1 - np.cos(a)) * K @ K


def _quat_to_R(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def _R_to_quat(R: np.ndarray) -> np.ndarray:
    from socdiff_jax.transforms import rotmat_to_quat

    return np.asarray(rotmat_to_quat(R), dtype=np.float64)


def gripper_error_and_jacobian(q: np.ndarray, pt: np.ndarray, Rt: np.ndarray, eps: float = 1e-6):
    """Pose error e (6,) = (position, rotation vector) from q's right_gripper to target (pt, Rt) and its
    geometric Jacobian J (6, 7) by forward differences of step eps (one batched FK of q and its 7
    neighbours). Both hybrid experts' DLS trackers step with these."""
    Ts = _gripper_T(np.concatenate([q[None], q[None] + eps * np.eye(7)]))
    p, R = Ts[0, :3, 3], Ts[0, :3, :3]
    J = np.empty((6, 7))
    J[:3] = ((Ts[1:, :3, 3] - p) / eps).T
    for j in range(7):
        J[3:, j] = _rotvec(Ts[1 + j, :3, :3] @ R.T) / eps
    return np.concatenate([pt - p, _rotvec(Rt @ R.T)]), J


def plan_hybrid(
    start: np.ndarray,
    goal_position: np.ndarray,
    goal_quat: np.ndarray,
    is_valid: Callable[[np.ndarray], bool],
    *,
    motion_valid: Callable[[np.ndarray, np.ndarray, float], bool] | None = None,
    accept: Callable[[np.ndarray], bool] | None = None,
    cfg: HybridExpertConfig = HybridExpertConfig(),
) -> HybridResult:
    """Hybrid expert for one problem: start (7,), target right_gripper pose -> (H, 7) trajectory."""
    from socdiff_jax.data import smoothing

    t0 = time.perf_counter()
    start = np.asarray(start, dtype=np.float64)
    assert start.shape == (7,), start.shape
    motion_valid = motion_valid or smoothing.motion_valid_from(is_valid)
    times: dict = {}
    if not is_valid(start):
        return HybridResult(None, "invalid_start", times=times)
    T0 = _gripper_T(start[None])[0]
    p0, R0 = T0[:3, 3], T0[:3, :3]
    pg, Rg = np.asarray(goal_position, dtype=np.float64), _quat_to_R(np.asarray(goal_quat, dtype=np.float64))
    dr = _rotvec(Rg @ R0.T)
    n = int(np.clip(max(np.linalg.norm(pg - p0) / cfg.position_step, np.linalg.norm(dr) / cfg.rotation_step), 10, 400))
    lo, hi = panda.JOINT_LIMITS[:, 0] + 1e-3, panda.JOINT_LIMITS[:, 1] - 1e-3
    eps = 1e-6
    q = start.copy()
    qs = [q.copy()]
    for k in range(1, n + 1):
        s = k / n
        pt, Rt = p0 + s * (pg - p0), _axis_angle(s * dr) @ R0
        for _ in range(cfg.iters_per_step + (3 if k == n else 0)):
            e, J = gripper_error_and_jacobian(q, pt, Rt, eps)
            JJt = J @ J.T + cfg.damping**2 * np.eye(6)
            J_pinv = J.T @ np.linalg.solve(JJt, np.eye(6))
            dq = J_pinv @ e + cfg.null_gain * (np.eye(7) - J_pinv @ J) @ (start - q)
            m = np.max(np.abs(dq))
            if m > cfg.max_joint_step:
                dq *= cfg.max_joint_step / m
            q = np.clip(q + dq, lo, hi)
        qs.append(q.copy())
    times["track"] = time.perf_counter() - t0
    path = np.stack(qs)
    # Resample to the horizon, uniform in end-effector path progress (the tracked steps are).
    x = np.linspace(0.0, len(path) - 1, cfg.horizon)
    wp = np.stack([np.interp(x, np.arange(len(path)), path[:, j]) for j in range(7)], axis=1)
    wp[0] = start
    res = judge(wp, pg, motion_valid, accept, times, miss_tolerance=cfg.miss_tolerance, jerk_limit=cfg.jerk_limit,
                check_step=cfg.check_step)
    times["total"] = time.perf_counter() - t0
    return res


def judge(wp: np.ndarray, target_position: np.ndarray, motion_valid, accept, times: dict, *,
          miss_tolerance: float, jerk_limit: float, check_step: float) -> HybridResult:
    """M-pi-nets' rejection rules and hindsight goal on waypoints (H, 7): the first rule broken sets the
    status (miss > miss_tolerance m, max |third difference| > jerk_limit, joint limits, collision
    between waypoints at check_step, accept); a kept trajectory's goal is its last gripper pose.
    Every hybrid expert here judges its output with this one function."""
    from socdiff_jax.data import smoothing

    Tl = _gripper_T(wp[-1:])[0]
    miss = float(np.linalg.norm(Tl[:3, 3] - np.asarray(target_position, np.float64)))
    res = HybridResult(None, "ok", Tl[:3, 3].copy(), _R_to_quat(Tl[:3, :3]), miss, times)
    if miss > miss_tolerance:
        res.status = "miss"
    elif np.max(np.abs(np.diff(wp, n=3, axis=0))) > jerk_limit:
        res.status = "jerk"
    elif not (np.all(wp >= panda.JOINT_LIMITS[:, 0]) and np.all(wp <= panda.JOINT_LIMITS[:, 1])):
        res.status = "limits"
    elif not smoothing.path_valid(wp, motion_valid, check_step):
        res.status = "collision"
    elif accept is not None and not accept(wp):
        res.status = "rejected"
    else:
        res.waypoints = wp
    return res
