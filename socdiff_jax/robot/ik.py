"""Batched numerical inverse kinematics for the Panda: Levenberg-Marquardt over many seeds.

One pose is solved from `num_seeds` starting configurations at once. Each seed runs
projected Levenberg-Marquardt on the 6-vector residual (position error, rotation log
error), with the geometric Jacobian read off one forward-kinematics pass and the joint
limits enforced by clipping every step (a projected method: the clipped point is the
one evaluated, so accepted steps never leave the limits). Results are ranked:
successes first, distinct solutions before their duplicates, then by error.

`solve_ik` is pure and unjitted; `solve_ik_jit` (one pose) and `solve_ik_batch_jit`
(P poses, vmapped) are the jitted entry points.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from socdiff_jax import transforms
from socdiff_jax.robot import panda
from socdiff_jax.robot.kinematics import Robot, forward_kinematics

#: Success thresholds (M-pi-nets style goal tolerance): 1 mm and 1 degree.
POSITION_TOLERANCE = 1e-3
ROTATION_TOLERANCE = np.deg2rad(1.0)
#: LM damping range; reaching MAX_DAMPING marks a seed as stalled.
MIN_DAMPING = 1e-6
MAX_DAMPING = 1e3


@struct.dataclass
class IKResult:
    """Ranked IK solutions of one target pose (S seeds; leading P axis when batched).

    Attributes:
      q: (S, 7) joint angles (rad), within `panda.JOINT_LIMITS`.
      position_error: (S,) distance (m) between the frame's and the target's origins.
      rotation_error: (S,) geodesic angle (rad) between the frame's and the target's rotations.
      success: (S,) bool, position_error <= 1 mm and rotation_error <= 1 deg.
      distinct: (S,) bool, a success at least `dedupe_tol` (max-abs, rad) from every
        better-ranked success; rows are ordered successes-and-distinct first.
    """

    q: jax.Array
    position_error: jax.Array
    rotation_error: jax.Array
    success: jax.Array
    distinct: jax.Array

    @property
    def num_solutions(self) -> jax.Array:
        """Number of distinct successful solutions (per pose)."""
        return jnp.sum(self.distinct, axis=-1)


@struct.dataclass
class _LMState:
    """Carry of the LM loop, for all seeds at once (S leading)."""

    it: jax.Array  # () iteration count
    q: jax.Array  # (S, 7)
    residual: jax.Array  # (S, 6)
    jac: jax.Array  # (S, 6, 7)
    cost: jax.Array  # (S,) 0.5 |residual|^2
    damping: jax.Array  # (S,) LM lambda
    done: jax.Array  # (S,) bool converged


def _vee(M):
    """(…, 3, 3) -> (…, 3): the vector of the skew part (M - M^T) / 2."""
    return 0.5 * jnp.stack(
        [M[..., 2, 1] - M[..., 1, 2], M[..., 0, 2] - M[..., 2, 0], M[..., 1, 0] - M[..., 0, 1]], axis=-1
    )


def rotation_log(R):
    """(…, 3, 3) rotation -> (…, 3) axis-angle vector (so(3) log), robust below pi."""
    s_axis = _vee(R)  # sin(theta) * axis
    sin = jnp.linalg.norm(s_axis, axis=-1)
    cos = 0.5 * (jnp.trace(R, axis1=-2, axis2=-1) - 1.0)
    theta = jnp.arctan2(sin, cos)
    # theta / sin(theta) -> 1 at theta = 0; the floor only matters within ~1e-6 of pi,
    # where the axis is ill-defined anyway (IK then still moves, just less directly).
    scale = jnp.where(sin < 1e-7, 1.0, theta / jnp.maximum(sin, 1e-7))
    return s_axis * scale[..., None]


def rotation_angle(R):
    """(…, 3, 3) rotation -> (…,) geodesic angle in [0, pi], accurate near 0 (atan2 form)."""
    sin = jnp.linalg.norm(_vee(R), axis=-1)
    cos = 0.5 * (jnp.trace(R, axis1=-2, axis2=-1) - 1.0)
    return jnp.arctan2(sin, cos)


def _chain_tables(robot: Robot, frame: int):
    """Static chain root -> `frame` and per-frame constants for a cheap local transform.

    For a revolute frame, T_parent_origin @ Rot(axis, q) = A + sin(q) B + (1 - cos(q)) C
    with A = T_parent_origin, B = A K, C = A K^2 (K the axis' cross-product matrix,
    Rodrigues' formula), so each step of the loop costs a few fused multiply-adds.
    Returns (chain frame indices (n,), joint index per chain frame (n,), A, B, C (n, 4, 4)).
    """
    chain = []
    f = frame
    while f >= 0:
        chain.append(f)
        f = robot.parent[f]
    chain = np.array(chain[::-1])
    A = robot.T_parent_origin[chain]
    ax = robot.axis[chain]
    zero = jnp.zeros_like(ax[:, 0])
    K = jnp.stack(
        [
            jnp.stack([zero, -ax[:, 2], ax[:, 1], zero], -1),
            jnp.stack([ax[:, 2], zero, -ax[:, 0], zero], -1),
            jnp.stack([-ax[:, 1], ax[:, 0], zero, zero], -1),
            jnp.stack([zero, zero, zero, zero], -1),
        ],
        axis=-2,
    )  # (n, 4, 4)
    B = transforms.mm(A, K)
    C = transforms.mm(B, K)
    joints = np.array([robot.joint_index[c] for c in chain])
    return chain, joints, A, B, C


def _chain_poses(tables, q):
    """World poses (n, 4, 4) of the chain frames for one configuration q (7,)."""
    _, joints, A, B, C = tables
    qf = q[np.maximum(joints, 0)] * (joints >= 0)
    local = A + jnp.sin(qf)[:, None, None] * B + (1.0 - jnp.cos(qf))[:, None, None] * C
    poses = [local[0]]
    for i in range(1, local.shape[0]):
        # Broadcast-multiply-sum fuses on CPU better than a stream of tiny dot ops.
        poses.append(jnp.sum(poses[-1][:, :, None] * local[i][None, :, :], axis=1))
    return jnp.stack(poses)


def _residual_and_jacobian(robot: Robot, tables, q, T_target):
    """One configuration: residual (6,) = (p_t - p, log(R_t R^T)) and geometric Jacobian (6, 7)."""
    _, joints, _, _, _ = tables
    T = _chain_poses(tables, q)
    T_ee = T[-1]
    p = T_ee[:3, 3]
    res = jnp.concatenate([T_target[:3, 3] - p, rotation_log(transforms.mm(T_target[:3, :3], T_ee[:3, :3].T))])
    rows = np.array([int(np.flatnonzero(joints == j)[0]) if j in joints else -1 for j in range(7)])
    moving = rows >= 0
    Tj = T[np.maximum(rows, 0)]  # (7, 4, 4) frame whose joint is joint j
    axis = robot.axis[tables[0][np.maximum(rows, 0)]]
    axes = transforms.einsum("jab,jb->ja", Tj[:, :3, :3], axis)  # world joint axes (7, 3)
    lin = jnp.cross(axes, p - Tj[:, :3, 3])
    # The rotation rows use the world angular velocity: the log residual's Jacobian is
    # identity at the solution, and LM tolerates the mismatch far from it.
    jac = jnp.concatenate([lin, axes], axis=-1).T * jnp.asarray(moving, T.dtype)  # (6, 7)
    return res, jac


def _cholesky_solve(A, b):
    """Solve A x = b for a batch of small SPD systems, unrolled: (S, n, n), (S, n) -> (S, n).

    XLA's LAPACK custom calls run one tiny matrix at a time on CPU; the unrolled form
    is elementwise over the batch and fuses.
    """
    n = A.shape[-1]
    L = [[None] * n for _ in range(n)]
    for j in range(n):
        d = A[:, j, j] - sum(L[j][k] * L[j][k] for k in range(j))
        L[j][j] = jnp.sqrt(d)  # A = J^T J + lambda I with lambda >= 1e-6: d > 0
        for i in range(j + 1, n):
            L[i][j] = (A[:, i, j] - sum(L[i][k] * L[j][k] for k in range(j))) / L[j][j]
    y = []
    for i in range(n):
        y.append((b[:, i] - sum(L[i][k] * y[k] for k in range(i))) / L[i][i])
    x = [None] * n
    for i in reversed(range(n)):
        x[i] = (y[i] - sum(L[k][i] * x[k] for k in range(i + 1, n))) / L[i][i]
    return jnp.stack(x, axis=-1)


def _errors(robot: Robot, q, T_target, frame: int):
    """One configuration: (position error (m), rotation error (rad))."""
    T_ee = forward_kinematics(robot, q)[frame]
    pos = jnp.linalg.norm(T_target[:3, 3] - T_ee[:3, 3])
    rot = rotation_angle(transforms.mm(T_target[:3, :3], T_ee[:3, :3].T))
    return pos, rot


def _rank(q, pos, rot, success, dedupe_tol):
    """Order seeds: successes first, distinct before duplicates, then by normalised error."""
    S = q.shape[0]
    score = pos / POSITION_TOLERANCE + rot / ROTATION_TOLERANCE
    order = jnp.lexsort((score, ~success))
    q, pos, rot, success, score = q[order], pos[order], rot[order], success[order], score[order]
    close = jnp.max(jnp.abs(q[:, None, :] - q[None, :, :]), axis=-1) < dedupe_tol  # (S, S)
    earlier = jnp.tril(jnp.ones((S, S), bool), k=-1)  # [i, j]: j ranked before i
    duplicate = jnp.any(close & earlier & success[None, :], axis=1)
    distinct = success & ~duplicate
    order = jnp.lexsort((score, ~distinct, ~success))
    return q[order], pos[order], rot[order], success[order], distinct[order]


def ik_seeds(key: jax.Array, num_seeds: int, q_init: jax.Array | None = None, dtype=jnp.float32) -> jax.Array:
    """(S, 7) starting configurations: uniform within the limits, the first rows replaced by q_init."""
    lower = jnp.asarray(panda.JOINT_LIMITS[:, 0], dtype)
    upper = jnp.asarray(panda.JOINT_LIMITS[:, 1], dtype)
    q0 = jax.random.uniform(key, (num_seeds, 7), dtype, lower, upper)
    if q_init is not None:
        q_init = jnp.atleast_2d(jnp.asarray(q_init, dtype))
        assert q_init.ndim == 2 and q_init.shape[1] == 7 and q_init.shape[0] <= num_seeds, q_init.shape
        q0 = q0.at[: q_init.shape[0]].set(jnp.clip(q_init, lower, upper))
    return q0


def solve_ik(
    robot: Robot,
    T_world_target: jax.Array,
    key: jax.Array,
    *,
    num_seeds: int = 64,
    frame: str = "right_gripper",
    q_init: jax.Array | None = None,
    **kwargs,
) -> IKResult:
    """Solve IK for one pose from `num_seeds` seeds in parallel; ranked `IKResult` (S = num_seeds).

    Args:
      robot: kinematic tables (`load_robot`).
      T_world_target: (4, 4) target pose of `frame` in the world (robot base) frame.
      key: PRNG key for the uniform random seeds.
      num_seeds: S, number of parallel LM runs (static).
      frame: name of the frame to place (static), default the M-pi-nets `right_gripper`.
      q_init: optional (7,) or (k, 7), k <= S, seeds used in place of the first random ones
        (clipped to the limits).
      **kwargs: solver options of `solve_ik_from_seeds` (max_iters, rotation_weight, ...).
    Returns:
      IKResult with S rows.
    """
    q0 = ik_seeds(key, num_seeds, q_init, robot.T_parent_origin.dtype)
    return solve_ik_from_seeds(robot, T_world_target, q0, frame=frame, **kwargs)


def solve_ik_from_seeds(
    robot: Robot,
    T_world_target: jax.Array,
    q0: jax.Array,
    *,
    frame: str = "right_gripper",
    max_iters: int = 30,
    rotation_weight: float = 0.3,
    initial_damping: float = 1e-2,
    dedupe_tol: float = 1e-2,
) -> IKResult:
    """Projected LM from given seeds q0 (S, 7) towards T_world_target (4, 4); ranked `IKResult`.

    Args:
      max_iters: LM iterations (static); the loop exits early once every seed converged
        or stalled.
      rotation_weight: weight (m per rad) of the rotation residual against position.
      initial_damping: starting LM lambda.
      dedupe_tol: two successes closer than this in every joint (rad) are duplicates.
    """
    assert T_world_target.shape == (4, 4), T_world_target.shape
    assert q0.ndim == 2 and q0.shape[1] == 7, q0.shape
    num_seeds = q0.shape[0]
    dtype = robot.T_parent_origin.dtype
    T_world_target = T_world_target.astype(dtype)
    q0 = q0.astype(dtype)
    f = robot.frame(frame)
    tables = _chain_tables(robot, f)
    lower = jnp.asarray(panda.JOINT_LIMITS[:, 0], dtype)
    upper = jnp.asarray(panda.JOINT_LIMITS[:, 1], dtype)
    weight = jnp.asarray([1.0, 1.0, 1.0, rotation_weight, rotation_weight, rotation_weight], dtype)

    res_jac = jax.vmap(lambda q: _residual_and_jacobian(robot, tables, q, T_world_target))

    def converged(res):
        # Stop a seed well inside the success tolerances so the float32 answer is safe.
        return (jnp.linalg.norm(res[:, :3], axis=-1) < 0.1 * POSITION_TOLERANCE) & (
            jnp.linalg.norm(res[:, 3:], axis=-1) < 0.1 * ROTATION_TOLERANCE
        )

    res, jac = res_jac(q0)
    wres = res * weight
    state = _LMState(
        it=jnp.zeros((), jnp.int32),
        q=q0,
        residual=res,
        jac=jac,
        cost=0.5 * jnp.sum(wres * wres, -1),
        damping=jnp.full((num_seeds,), initial_damping, dtype),
        done=converged(res),
    )

    def cond(s: _LMState):
        return (s.it < max_iters) & ~jnp.all(s.done)

    def body(s: _LMState) -> _LMState:
        wj = s.jac * weight[None, :, None]  # (S, 6, 7)
        wr = s.residual * weight
        A = transforms.einsum("sij,sik->sjk", wj, wj) + s.damping[:, None, None] * jnp.eye(7, dtype=dtype)
        g = transforms.einsum("sij,si->sj", wj, wr)
        dq = _cholesky_solve(A, g)
        q_new = jnp.clip(s.q + dq, lower, upper)
        res_new, jac_new = res_jac(q_new)
        wres_new = res_new * weight
        cost_new = 0.5 * jnp.sum(wres_new * wres_new, -1)
        # Accept improving steps only; finished seeds are frozen so their error stays put.
        accept = (cost_new < s.cost) & ~s.done
        a2 = accept[:, None]
        damping_new = jnp.clip(jnp.where(accept, s.damping * 0.3, s.damping * 4.0), MIN_DAMPING, MAX_DAMPING)
        return _LMState(
            it=s.it + 1,
            q=jnp.where(a2, q_new, s.q),
            residual=jnp.where(a2, res_new, s.residual),
            jac=jnp.where(accept[:, None, None], jac_new, s.jac),
            cost=jnp.where(accept, cost_new, s.cost),
            damping=damping_new,
            # A seed whose damping hit the ceiling keeps failing to improve: a local minimum
            # (often pinned at a limit); counting it done lets the loop exit early.
            done=s.done | (accept & converged(res_new)) | (damping_new >= MAX_DAMPING),
        )

    state = jax.lax.while_loop(cond, body, state)
    pos, rot = jax.vmap(lambda q: _errors(robot, q, T_world_target, f))(state.q)
    success = (pos <= POSITION_TOLERANCE) & (rot <= ROTATION_TOLERANCE)
    q, pos, rot, success, distinct = _rank(state.q, pos, rot, success, dedupe_tol)
    assert q.shape == (num_seeds, 7), q.shape
    return IKResult(q=q, position_error=pos, rotation_error=rot, success=success, distinct=distinct)


_SOLVER_STATIC = ("frame", "max_iters", "rotation_weight", "initial_damping", "dedupe_tol")
_STATIC = ("num_seeds",) + _SOLVER_STATIC

#: Jitted `solve_ik_from_seeds`; one executable per (S, frame, solver options).
solve_ik_from_seeds_jit = jax.jit(solve_ik_from_seeds, static_argnames=_SOLVER_STATIC)
_ik_seeds_jit = jax.jit(ik_seeds, static_argnames=("num_seeds", "dtype"))


def solve_ik_jit(
    robot: Robot,
    T_world_target: jax.Array,
    key: jax.Array,
    *,
    num_seeds: int = 64,
    frame: str = "right_gripper",
    q_init: jax.Array | None = None,
    **kwargs,
) -> IKResult:
    """Jitted `solve_ik`: seeds and solver are compiled apart, so q_init reuses the solver's executable."""
    q0 = _ik_seeds_jit(key, num_seeds, q_init, robot.T_parent_origin.dtype)
    return solve_ik_from_seeds_jit(robot, T_world_target, q0, frame=frame, **kwargs)


def solve_ik_batch(robot: Robot, T_world_target: jax.Array, key: jax.Array, **kwargs) -> IKResult:
    """P poses at once: T_world_target (P, 4, 4) -> IKResult with leading P axis (one key split P ways)."""
    assert T_world_target.ndim == 3 and T_world_target.shape[1:] == (4, 4), T_world_target.shape
    keys = jax.random.split(key, T_world_target.shape[0])
    q_init = kwargs.pop("q_init", None)
    if q_init is None:
        return jax.vmap(lambda T, k: solve_ik(robot, T, k, **kwargs))(T_world_target, keys)
    return jax.vmap(lambda T, k, q: solve_ik(robot, T, k, q_init=q, **kwargs))(T_world_target, keys, q_init)


#: Jitted `solve_ik_batch`; q_init, if given, is (P, 7) or (P, k, 7).
solve_ik_batch_jit = jax.jit(solve_ik_batch, static_argnames=_STATIC)

