"""Hybrid (local) expert with a gripper-level planner, closer to M-pi-nets' (SE(3) AIT* for the
floating gripper + Geometric Fabrics) than `hybrid_expert.plan_hybrid`:

1. the floating gripper (the Panda sphere model's link7, hand and finger spheres, all rigid
   with the right_gripper frame, inflated by a margin) is planned from the start's gripper
   pose to the target pose with OMPL AORRTC (asymptotically optimal RRT-Connect, path-length
   objective; the Python bindings of OMPL 2.0.1 wrap no AIT*), first over position x progress
   along the start-goal slerp, then, if that fails, over all of SE(3); then simplified. A
   straight / slerp path is used as it is when it is free;
2. the gripper path is followed in joint space by damped-least-squares IK whose null space
   carries a pull toward the start configuration and a repulsion of the arm's spheres from
   the obstacles (a smooth one-sided quadratic penalty on sphere-obstacle signed distances,
   gradient by finite differences of one numba call per configuration);
3. M-pi-nets' rejection rules as `plan_hybrid` applies them (5 cm final miss, max |third
   difference| > 0.15 rad, joint limits, collision via `motion_valid`, optional `accept`),
   50 waypoints, goal revised in hindsight to the right_gripper pose of the last waypoint.

Shapes: T a (4, 4) homogeneous pose, q (7,), G gripper spheres, S arm spheres.
"""
from __future__ import annotations

import dataclasses
import functools
import itertools
import math
import time
from collections.abc import Callable

import numba
import numpy as np
from llvmlite import ir
from numba.core import cgutils
from numba.extending import intrinsic

from socdiff_jax.check.spheres_check import (
    cuboid_excess,
    cylinder_excess,
    frames_into,
    frames_tail,
    place_spheres,
)
from socdiff_jax.data.hybrid_expert import (
    NEAR_PI,
    HybridResult,
    _axis_angle,
    _gripper_T,
    _quat_to_R,
    _R_to_quat,
    _rotvec,
    judge,
)
from socdiff_jax.data.hybrid_expert import STATUSES as _SIMPLE_STATUSES
from socdiff_jax.robot import panda

#: plan_hybrid's statuses plus "no_path" (the gripper planner found no path).
STATUSES = _SIMPLE_STATUSES + ("no_path",)
#: right_gripper -> panda_link7 origin offset along the gripper's z axis (m): link8 is link7
#: + 0.107 z and right_gripper is link8 + 0.1 z (both along the same z).
_WRIST_OFFSET = 0.207
#: Frames whose spheres make up the floating gripper.
#: link7 is rigid with the gripper (link8 is a fixed flange on it, the hand is fixed on link8), so
#: the wrist's spheres travel with the floating gripper too.
GRIPPER_LINKS = ("panda_link7", "panda_hand", "panda_leftfinger", "panda_rightfinger")


@dataclasses.dataclass(frozen=True)
class HybridPlannedConfig:
    """Settings of the planned hybrid expert.

    Attributes:
      planner: "aorrtc" (default), "bitstar", "rrtstar" (optimising, path length) or "rrtconnect"
        (first solution). Measured on 24 dresser + 24 cubby problems, all else equal: RRT-Connect
        34 solved, AORRTC 37; RRT-Connect's gripper paths were 2 to 6 times longer than direct and
        turned up to 9 rad on the way.
      time_limit: OMPL budget per gripper plan (s).
      check_budget: an optimising planner also stops after this many validity checks (about
        0.3 s here): with a fixed seed the plan then does not depend on the machine's speed.
      gripper_margin: inflation of the gripper spheres while planning (m): room for tracking error.
      position_low, position_high: SE(3) position bounds of the gripper planner (m, world).
      reach_radius: the planned gripper's wrist point (link7 origin) stays within this distance
        of the shoulder (panda_link2 origin), so that the arm can follow (m).
      base_radius: the planned gripper's right_gripper and wrist points stay this far (m) from
        the base's vertical axis (paths that wrap around the robot's own body are neither
        trackable nor self-collision-free); lowered to 95% of the ends' distance if an end is closer.
      attempts: gripper plans tried (seeds seed, seed + 1, ...) until one is followed within the
        rejection rules; straight paths and problems without obstacles get one.
      rotation_weight: weight of SO(3) in the SE(3) planner's distance.
      simplify: rounds of OMPL reduceVertices + partialShortcutPath (or "max": simplifyMax).
      geodesic_first: plan first over (position, progress along the start-goal slerp), where the
        orientation cannot wander, then over SE(3) if that fails.
      geodesic_scale: metres of that space per radian of the slerp (rotation vs translation cost).
      ompl_resolution: OMPL motion checking step (SE(3) distance units: m + half-angle rad); a
        point between checks is within half a step (5 mm) of a checked one, inside the margin.
      straight_step: step at which the straight gripper path is checked (m; rad at twice it).
      retreat_max, retreat_step: when a start or target gripper pose is invalid for the
        inflated spheres (goals near surfaces), the planner's end is backed off (gripper -z,
        world +z, toward the base, world +-x, +-y) up to retreat_max in steps of retreat_step
        (m), and joined straight; failing that, the unmargined spheres are tried.
      position_step, rotation_step: step of the tracked gripper targets (m, rad).
      iters_per_step, damping, null_gain, max_joint_step: DLS tracking as in plan_hybrid.
      max_iters_per_step, track_tolerance: iterations go on (up to the max) while the position
        error exceeds track_tolerance (m) or the rotation error 10 x that (rad): measured, a 2-
        iteration follower lags 3 to 5 cm behind the plan in drawers and hits the boards.
      repulsion_gain: gain of the null-space obstacle repulsion.
      repulsion_margin: sphere-obstacle distance below which the penalty acts (m).
      limit_gain, limit_band: null-space push (gain, 1/s-like) away from joint limits closer than
        limit_band (rad).
      flip_yaw: also try the target turned by pi about the gripper's z (the hand is two-fold
        symmetric; the goal is revised in hindsight to what was reached, and M-pi-nets' rules
        test only the position miss), first when it keeps joint 7 inside its limits (measured:
        following an orientation that needs q7 past its limit leaves the hand turned by up to
        1.8 rad from the plan, into drawer boards).
      smooth_passes: passes of a 3-tap moving average over the tracked joint path (ends fixed)
        before resampling: the tracked path has kinks at the planned path's vertices.
      jerk_smoothing: passes of the same average over the 50 output waypoints (ends fixed), tried
        in order until the jerk rule holds (a planned path's corners are sharp at 50 waypoints);
        every later rule is applied to the smoothed waypoints.
      simple_fallback: when every planned attempt fails, return `hybrid_expert.plan_hybrid`'s
        trajectory if it passes (measured: 3 of 96 problems, ~0.05 s each), so that this expert
        solves a superset of what the simple one solves on the same problem.
      horizon, miss_tolerance, jerk_limit, check_step: output and M-pi-nets' rejection rules.
    """

    planner: str = "aorrtc"
    time_limit: float = 1.0
    check_budget: int = 50000
    gripper_margin: float = 0.01
    position_low: tuple = (-1.2, -1.2, -0.2)
    position_high: tuple = (1.2, 1.2, 1.4)
    reach_radius: float = 0.79
    base_radius: float = 0.25
    attempts: int = 3
    ompl_resolution: float = 0.01
    rotation_weight: float = 1.0
    simplify: object = 3
    geodesic_first: bool = True
    geodesic_scale: float = 0.2
    straight_step: float = 0.005
    retreat_max: float = 0.12
    retreat_step: float = 0.005
    position_step: float = 0.01
    rotation_step: float = 0.05
    iters_per_step: int = 2
    max_iters_per_step: int = 8
    track_tolerance: float = 0.003
    damping: float = 0.05
    null_gain: float = 0.05
    max_joint_step: float = 0.1
    repulsion_gain: float = 20.0
    repulsion_margin: float = 0.04
    limit_gain: float = 1.0
    limit_band: float = 0.3
    flip_yaw: bool = True
    smooth_passes: int = 4
    jerk_smoothing: tuple = (0, 2, 4, 8)
    simple_fallback: bool = True
    horizon: int = 50
    miss_tolerance: float = 0.05
    jerk_limit: float = 0.15
    check_step: float = 0.025


# ------------------------------------------------------------------ geometry tables


def obstacle_tables(obstacles: dict) -> tuple[np.ndarray, np.ndarray]:
    """Obstacle dict (generate.py / `io.filtered_obstacles` keys) -> cuboid (B, 16), cylinder (Y, 15) tables:
    `spheres_check.obstacle_tables` (zero-volume primitives dropped), rotations in float64."""
    from socdiff_jax.check.spheres_check import obstacle_tables as tables
    from socdiff_jax.data.generate import _NumpyScene

    return tables(_NumpyScene(obstacles), rotmat=_quat_to_R)


@numba.njit(cache=True)
def _signed_distance(px, py, pz, cub, cyl, b_is_cyl, b):
    """Signed distance (m) of a point to cuboid / cylinder b (negative inside)."""
    if not b_is_cyl:
        out2, inside = cuboid_excess(px, py, pz, cub, b)
        return np.sqrt(out2) if out2 > 0.0 else inside
    er, ez = cylinder_excess(px, py, pz, cyl, b)
    if er > 0.0 or ez > 0.0:
        return np.sqrt(max(er, 0.0) ** 2 + max(ez, 0.0) ** 2)
    return max(er, ez)


@numba.njit(cache=True)
def _near_distance(px, py, pz, r, cub, cyl, b_is_cyl, b, reach):
    """Surface distance (m) of sphere (p, r) to obstacle b, or +inf where b's bounding sphere is
    farther than reach from the sphere's surface (the pairs both kernels below prune)."""
    t = cyl if b_is_cyl else cub
    lim = t[b, 14 if b_is_cyl else 15] + r + reach
    dx, dy, dz = px - t[b, 0], py - t[b, 1], pz - t[b, 2]
    if dx * dx + dy * dy + dz * dz > lim * lim:
        return np.inf
    return _signed_distance(px, py, pz, cub, cyl, b_is_cyl, b) - r


@numba.njit(cache=True)
def _min_clearance(world, rad, cub, cyl, cutoff):
    """Smallest sphere-surface-to-obstacle distance of spheres (N, 3), radii (N,); cutoff prunes far pairs."""
    best = cutoff
    for s in range(world.shape[0]):
        px, py, pz = world[s, 0], world[s, 1], world[s, 2]
        for b in range(cub.shape[0]):
            best = min(best, _near_distance(px, py, pz, rad[s], cub, cyl, False, b, best))
        for b in range(cyl.shape[0]):
            best = min(best, _near_distance(px, py, pz, rad[s], cub, cyl, True, b, best))
    return best


@numba.njit(cache=True)
def _penalty(world, rad, env, cub, cyl, margin):
    """Sum over env spheres and obstacles of max(0, margin - distance)^2 (C1 in the centres)."""
    return _penalty_tail(world, rad, env, cub, cyl, margin, 0, 0.0, np.empty(0))


@numba.njit(cache=True)
def _place(T, local, out):
    """World centres (G, 3) of gripper-local sphere centres (G, 3) under pose T (4, 4)."""
    for s in range(local.shape[0]):
        for a in range(3):
            out[s, a] = T[a, 0] * local[s, 0] + T[a, 1] * local[s, 1] + T[a, 2] * local[s, 2] + T[a, 3]


@intrinsic
def _fma(typingctx, a, b, c):
    """Fused multiply-add a * b + c, rounded once (LLVM's llvm.fma: exact on every target)."""
    sig = numba.types.float64(numba.types.float64, numba.types.float64, numba.types.float64)

    def codegen(context, builder, signature, args):
        d = ir.DoubleType()
        fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(d, [d, d, d]), "llvm.fma.f64")
        return builder.call(fn, args)

    return sig, codegen


@numba.njit(cache=True)
def _mm_fma(A, B, out):
    """out = A @ B for square (n, n) blocks, each entry the running fma over the inner index from 0.0:
    the rounding of numpy's (OpenBLAS's) small dgemm, so that the result equals numpy's bit for bit
    (checked by benchmarks/check_hybrid_kernels.py against `hybrid_expert.gripper_error_and_jacobian`)."""
    n = out.shape[0]
    for i in range(n):
        for k in range(n):
            acc = 0.0
            for l in range(n):
                acc = _fma(A[i, l], B[l, k], acc)
            out[i, k] = acc


@numba.njit(cache=True)
def _arm_world(q, Tpo, axis, jidx, parent, sframe, scenter, frames, world):
    """World centres (S, 3) of the arm spheres of configuration q (7,) (numba FK)."""
    frames_into(q, Tpo, axis, jidx, parent, frames)
    place_spheres(frames, sframe, scenter, world)


@numba.njit(cache=True)
def _penalty_and_grad(q, eps, tables, sframe, env, scenter, srad, cub, cyl, margin, frames, world, grad):
    """Penalty of q (7,) and its forward-difference gradient into grad (7,)."""
    Tpo, axis, jidx, parent = tables
    _arm_world(q, Tpo, axis, jidx, parent, sframe, scenter, frames, world)
    p0 = _penalty(world, srad, env, cub, cyl, margin)
    qq = q.copy()
    for j in range(q.shape[0]):
        qq[j] = q[j] + eps
        _arm_world(qq, Tpo, axis, jidx, parent, sframe, scenter, frames, world)
        grad[j] = (_penalty(world, srad, env, cub, cyl, margin) - p0) / eps
        qq[j] = q[j]
    return p0


@numba.njit(cache=True)
def _penalty_tail(world, rad, env, cub, cyl, margin, s0, acc, prefix):
    """`_penalty`'s running sum continued from sphere s0 with acc (the sum over spheres < s0); the
    sum before each sphere s >= s0 goes into prefix[s] (prefix[S] = the total) when prefix has S + 1
    entries."""
    store = prefix.shape[0] == world.shape[0] + 1
    for s in range(s0, world.shape[0]):
        if store:
            prefix[s] = acc
        if not env[s]:
            continue
        px, py, pz = world[s, 0], world[s, 1], world[s, 2]
        for b in range(cub.shape[0]):
            g = margin - _near_distance(px, py, pz, rad[s], cub, cyl, False, b, margin)
            if g > 0.0:
                acc += g * g
        for b in range(cyl.shape[0]):
            g = margin - _near_distance(px, py, pz, rad[s], cub, cyl, True, b, margin)
            if g > 0.0:
                acc += g * g
    if store:
        prefix[world.shape[0]] = acc
    return acc


@numba.njit(cache=True)
def _penalty_and_grad_tail(q, eps, tables, sframe, env, scenter, srad, cub, cyl, margin, frames, world, grad,
                           jframe, jsphere, base, prefix):
    """`_penalty_and_grad`, the same numbers bit for bit, with less work: moving joint j changes only
    frames >= jframe[j] (its frame and, in the Panda's chain order, every later one) and so only the
    spheres >= jsphere[j] (spheres are sorted by frame); the penalty's running sum over the spheres
    before them is the unmoved one's, prefix[jsphere[j]]. base: scratch (F, 4, 4) of the unmoved frames."""
    Tpo, axis, jidx, parent = tables
    frames_into(q, Tpo, axis, jidx, parent, base)
    place_spheres(base, sframe, scenter, world)
    p0 = _penalty_tail(world, srad, env, cub, cyl, margin, 0, 0.0, prefix)
    qq = q.copy()
    for j in range(q.shape[0]):
        qq[j] = q[j] + eps
        frames[:, :, :] = base
        frames_tail(qq, Tpo, axis, jidx, parent, frames, jframe[j])
        s0 = jsphere[j]
        for s in range(s0, sframe.shape[0]):
            f = sframe[s]
            for a in range(3):
                world[s, a] = (frames[f, a, 0] * scenter[s, 0] + frames[f, a, 1] * scenter[s, 1]
                               + frames[f, a, 2] * scenter[s, 2] + frames[f, a, 3])
        grad[j] = (_penalty_tail(world, srad, env, cub, cyl, margin, s0, prefix[s0], prefix[:0]) - p0) / eps
        qq[j] = q[j]
    return p0


@functools.lru_cache(maxsize=1)
def gripper_spheres() -> tuple[np.ndarray, np.ndarray]:
    """Hand and finger spheres of the Panda sphere model in the right_gripper frame: centres (G, 3), radii (G,)."""
    from socdiff_jax.robot import spheres as spheres_mod

    center, radius, frames = spheres_mod._fitted()
    T = _frames_np(panda.NEUTRAL[None])[0]
    T_rg_inv = np.linalg.inv(T[panda.FRAME_INDEX["right_gripper"]])
    keep = [i for i, f in enumerate(frames) if panda.FRAME_NAMES[f] in GRIPPER_LINKS]
    local = np.stack([(T_rg_inv @ T[frames[i]] @ np.append(center[i], 1.0))[:3] for i in keep])
    return np.ascontiguousarray(local), np.asarray(radius)[keep].copy()


def _frames_np(qs: np.ndarray) -> np.ndarray:
    from socdiff_jax.scene.io import forward_kinematics_np

    return forward_kinematics_np(qs)


class GripperChecker:
    """Floating-gripper validity against one scene's obstacles (sphere model, conservative)."""

    def __init__(self, obstacles: dict, margin: float = 0.0):
        self.cub, self.cyl = obstacle_tables(obstacles)
        local, rad = gripper_spheres()
        self.local, self.rad, self.margin = local, rad + margin, margin
        self._world = np.zeros_like(local)
        self._T = np.eye(4)  # scratch pose of the numba state checks

    def clearance(self, T: np.ndarray) -> float:
        """Smallest distance (m) between the (inflated) gripper spheres and an obstacle at pose T (4, 4), capped at 1."""
        T = np.ascontiguousarray(T, dtype=np.float64)
        assert T.shape == (4, 4), T.shape
        _place(T, self.local, self._world)
        return float(_min_clearance(self._world, self.rad, self.cub, self.cyl, 1.0))

    def __call__(self, T: np.ndarray) -> bool:
        """Pose T (4, 4) of right_gripper -> no inflated gripper sphere penetrates an obstacle."""
        T = np.ascontiguousarray(T, dtype=np.float64)
        _place(T, self.local, self._world)
        # A cutoff just above 0 prunes every obstacle farther than touching: a yes/no answer.
        return bool(_min_clearance(self._world, self.rad, self.cub, self.cyl, 1e-9) > 0.0)

    def state_ok(self, x, y, z, qw, qx, qy, qz, params: np.ndarray) -> bool:
        """One SE(3) state (position, unit quaternion wxyz) under the planner's workspace `params` (11,)."""
        return bool(_se3_ok(x, y, z, qw, qx, qy, qz, self.local, self.rad, self.cub, self.cyl, params, self._T,
                            self._world))

    def geodesic_ok(self, x, y, z, frac, R0, k, theta, params: np.ndarray) -> bool:
        """Position (x, y, z) with orientation exp(frac theta [k]x) R0 under the workspace `params` (11,)."""
        return bool(_geodesic_ok(x, y, z, frac, R0, k, theta, self.local, self.rad, self.cub, self.cyl, params,
                                 self._T, self._world))

    def context(self, params: np.ndarray, R0: np.ndarray | None = None, k: np.ndarray | None = None,
                theta: float = 0.0, L: float = 1.0) -> np.ndarray:
        """Everything `_se3_ok_ctx` / `_geodesic_ok_ctx` read, packed into one float64 buffer (layout in
        `_ctx_views`), so that OMPL's per-state callback passes numba one array instead of ten: the
        same checks as `state_ok` / `geodesic_ok(x, y, z, u / L, R0, k, theta, params)`, bit for bit."""
        R0 = np.eye(3) if R0 is None else np.asarray(R0, np.float64)
        k = np.array([0.0, 0.0, 1.0]) if k is None else np.asarray(k, np.float64)
        K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
        KK = np.empty((3, 3))
        _mm_fma(K, K, KK)  # = numba's K @ K in _geodesic_ok (BLAS dgemm rounds as a running fma)
        G, B, Y = len(self.local), len(self.cub), len(self.cyl)
        head = np.array([G, B, self.cub.shape[1], Y, self.cyl.shape[1]], np.float64)
        gloc = self.local.mean(axis=0)
        # The gripper's bounding sphere (see _free): + the 1e-9 cutoff + 1 mm against rounding.
        gR = float(np.max(np.linalg.norm(self.local - gloc, axis=1) + self.rad)) + 1e-9 + 1e-3
        parts = [head, self.local.ravel(), self.rad, self.cub.ravel(), self.cyl.ravel(),
                 np.asarray(params, np.float64), np.eye(4).ravel(), np.zeros(3 * G), R0.ravel(), k,
                 np.array([float(theta), float(L)]), K.ravel(), KK.ravel(), np.zeros(18), gloc, [gR],
                 np.zeros(B + Y)]
        return np.ascontiguousarray(np.concatenate(parts), np.float64)


@numba.njit(cache=True)
def _pose_ok(T, local, rad, cub, cyl, params, world):
    """Workspace rules and gripper spheres of one pose T (4, 4).

    params: position low (3), high (3), shoulder (3), reach radius, base radius.
    """
    if not _workspace_ok(T, params):
        return False
    _place(T, local, world)
    return _min_clearance(world, rad, cub, cyl, 1e-9) > 0.0


@numba.njit(cache=True)
def _workspace_ok(T, params):
    """The planned gripper's workspace rules for pose T (4, 4) (params as `_pose_ok`'s): inside the position
    box, the wrist within reach of the shoulder, the gripper and wrist points outside the base's radius."""
    x, y, z = T[0, 3], T[1, 3], T[2, 3]
    if x < params[0] or y < params[1] or z < params[2] or x > params[3] or y > params[4] or z > params[5]:
        return False
    wx, wy, wz = x - _WRIST_OFFSET * T[0, 2], y - _WRIST_OFFSET * T[1, 2], z - _WRIST_OFFSET * T[2, 2]
    dx, dy, dz = wx - params[6], wy - params[7], wz - params[8]
    if dx * dx + dy * dy + dz * dz > params[9] * params[9]:
        return False
    return not (x * x + y * y < params[10] * params[10] or wx * wx + wy * wy < params[10] * params[10])


@numba.njit(cache=True)
def _free(world, rad, cub, cyl, gx, gy, gz, gR, skip):
    """`_min_clearance(world, rad, cub, cyl, 1e-9) > 0.0` (the same answer in every case), faster.

    An obstacle whose bounding sphere is farther than gR from the gripper's centre (gx, gy, gz), gR
    bounding every sphere (its distance from the centre + its radius) plus the 1e-9 cutoff plus 1 mm
    against rounding, has every pair pruned there (`_near_distance` gives +inf): skipping it changes
    nothing, the other pairs are visited in the same order with the same running minimum. And once
    the minimum is <= 0 it can only fall: the answer is False. skip: scratch (B + Y,)."""
    B, Y = cub.shape[0], cyl.shape[0]
    near = 0
    for b in range(B):
        dx, dy, dz = gx - cub[b, 0], gy - cub[b, 1], gz - cub[b, 2]
        lim = cub[b, 15] + gR
        far = dx * dx + dy * dy + dz * dz > lim * lim
        skip[b] = 1.0 if far else 0.0
        near += 0 if far else 1
    for b in range(Y):
        dx, dy, dz = gx - cyl[b, 0], gy - cyl[b, 1], gz - cyl[b, 2]
        lim = cyl[b, 14] + gR
        far = dx * dx + dy * dy + dz * dz > lim * lim
        skip[B + b] = 1.0 if far else 0.0
        near += 0 if far else 1
    if near == 0:
        return True
    best = 1e-9
    for s in range(world.shape[0]):
        px, py, pz = world[s, 0], world[s, 1], world[s, 2]
        for b in range(B):
            if skip[b] == 0.0:
                best = min(best, _near_distance(px, py, pz, rad[s], cub, cyl, False, b, best))
        for b in range(Y):
            if skip[B + b] == 0.0:
                best = min(best, _near_distance(px, py, pz, rad[s], cub, cyl, True, b, best))
        if best <= 0.0:
            return False
    return best > 0.0


@numba.njit(cache=True)
def _pose_free(T, local, rad, cub, cyl, params, world, gloc, gR, skip):
    """`_pose_ok(T, local, rad, cub, cyl, params, world)` through `_free` (T a rotation: it moves the
    gripper's bounding sphere, centre gloc (3,) local, rigidly)."""
    if not _workspace_ok(T, params):
        return False
    _place(T, local, world)
    gx = T[0, 0] * gloc[0] + T[0, 1] * gloc[1] + T[0, 2] * gloc[2] + T[0, 3]
    gy = T[1, 0] * gloc[0] + T[1, 1] * gloc[1] + T[1, 2] * gloc[2] + T[1, 3]
    gz = T[2, 0] * gloc[0] + T[2, 1] * gloc[1] + T[2, 2] * gloc[2] + T[2, 3]
    return _free(world, rad, cub, cyl, gx, gy, gz, gR, skip)


@numba.njit(cache=True)
def _quat_pose(T, x, y, z, qw, qx, qy, qz):
    """T (4, 4) <- the pose of position (x, y, z) and quaternion (qw, qx, qy, qz), normalised (rows 0-2)."""
    n = np.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    w, a, b, c = qw / n, qx / n, qy / n, qz / n
    T[0, 0], T[0, 1], T[0, 2] = 1 - 2 * (b * b + c * c), 2 * (a * b - w * c), 2 * (a * c + w * b)
    T[1, 0], T[1, 1], T[1, 2] = 2 * (a * b + w * c), 1 - 2 * (a * a + c * c), 2 * (b * c - w * a)
    T[2, 0], T[2, 1], T[2, 2] = 2 * (a * c - w * b), 2 * (b * c + w * a), 1 - 2 * (a * a + b * b)
    T[0, 3], T[1, 3], T[2, 3] = x, y, z


@numba.njit(cache=True)
def _se3_ok(x, y, z, qw, qx, qy, qz, local, rad, cub, cyl, params, T, world):
    """`_pose_ok` of one SE(3) state (position, quaternion wxyz): one numba call (OMPL's hot path)."""
    _quat_pose(T, x, y, z, qw, qx, qy, qz)
    return _pose_ok(T, local, rad, cub, cyl, params, world)


@numba.njit(cache=True)
def _geodesic_ok(x, y, z, frac, R0, k, theta, local, rad, cub, cyl, params, T, world):
    """`_pose_ok` of position (x, y, z) with orientation exp(frac theta [k]x) R0 (the start-goal slerp)."""
    ph = frac * theta
    sn, cs = np.sin(ph), 1.0 - np.cos(ph)
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    R = np.eye(3) + sn * K + cs * (K @ K)
    Rf = R @ R0
    for i in range(3):
        for j in range(3):
            T[i, j] = Rf[i, j]
    T[0, 3], T[1, 3], T[2, 3] = x, y, z
    return _pose_ok(T, local, rad, cub, cyl, params, world)


_WARM: list = []


def warm_numba() -> float:
    """Compile (or load from numba's cache) the kernels OMPL's validity callbacks call, once per process;
    returns the seconds it took (0 after the first call).

    Without it the first geodesic / SE(3) solve of a process compiles `_geodesic_ok_ctx` / `_se3_ok_ctx` inside
    its first validity check, i.e. inside the planner's `time_limit`: a solve that hits the time limit
    before `check_budget` gives a path that depends on the machine's speed (measured: 1.5 s for the
    first check after a code change, the solve then stopped by time)."""
    if _WARM:
        return 0.0
    from socdiff_jax.data.generate import _empty_obstacles

    t0 = time.perf_counter()
    checker = GripperChecker(_empty_obstacles(), 0.0)
    buf = checker.context(np.zeros(11))
    _geodesic_ok_ctx(0.0, 0.0, 0.0, 0.0, buf)
    _se3_ok_ctx(0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, buf)
    _WARM.append(True)
    return time.perf_counter() - t0


@numba.njit(cache=True)
def _ctx_views(buf):
    """Views of a `GripperChecker.context` buffer: local (G, 3), rad (G,), cub (B, 16), cyl (Y, 15),
    params (11,), T (4, 4) and world (G, 3) scratch, R0 (3, 3), k (3,), theta, L, K, KK (3, 3), R, Rf
    (3, 3) scratch, the gripper's bounding sphere (local centre (3,), radius), skip (B + Y,) scratch."""
    G, B, cb, Y, cy = int(buf[0]), int(buf[1]), int(buf[2]), int(buf[3]), int(buf[4])
    o = 5
    local = buf[o:o + 3 * G].reshape((G, 3))
    o += 3 * G
    rad = buf[o:o + G]
    o += G
    cub = buf[o:o + B * cb].reshape((B, cb))
    o += B * cb
    cyl = buf[o:o + Y * cy].reshape((Y, cy))
    o += Y * cy
    params = buf[o:o + 11]
    o += 11
    T = buf[o:o + 16].reshape((4, 4))
    o += 16
    world = buf[o:o + 3 * G].reshape((G, 3))
    o += 3 * G
    R0 = buf[o:o + 9].reshape((3, 3))
    k = buf[o + 9:o + 12]
    theta, L = buf[o + 12], buf[o + 13]
    o += 14
    K = buf[o:o + 9].reshape((3, 3))
    KK = buf[o + 9:o + 18].reshape((3, 3))
    R = buf[o + 18:o + 27].reshape((3, 3))
    Rf = buf[o + 27:o + 36].reshape((3, 3))
    o += 36
    gloc, gR, skip = buf[o:o + 3], buf[o + 3], buf[o + 4:o + 4 + B + Y]
    return local, rad, cub, cyl, params, T, world, R0, k, theta, L, K, KK, R, Rf, gloc, gR, skip


@numba.njit(cache=True)
def _se3_ok_ctx(x, y, z, qw, qx, qy, qz, buf):
    """`_se3_ok` with its arrays in one context buffer (OMPL's SE(3) hot path): the same pose, then
    `_pose_free` (= `_pose_ok`)."""
    local, rad, cub, cyl, params, T, world, _, _, _, _, _, _, _, _, gloc, gR, skip = _ctx_views(buf)
    _quat_pose(T, x, y, z, qw, qx, qy, qz)
    return _pose_free(T, local, rad, cub, cyl, params, world, gloc, gR, skip)


@numba.njit(cache=True)
def _geodesic_ok_ctx(x, y, z, u, buf):
    """`_geodesic_ok(x, y, z, u / L, ...)` with its arrays in one context buffer and K @ K precomputed:
    the same arithmetic (R = (I + sin K) + (1 - cos) KK, then R @ R0 as a running fma, as BLAS rounds it)."""
    local, rad, cub, cyl, params, T, world, R0, _k, theta, L, K, KK, R, Rf, gloc, gR, skip = _ctx_views(buf)
    ph = (u / L) * theta
    sn, cs = np.sin(ph), 1.0 - np.cos(ph)
    for i in range(3):
        for j in range(3):
            R[i, j] = ((1.0 if i == j else 0.0) + sn * K[i, j]) + cs * KK[i, j]
    _mm_fma(R, R0, Rf)
    for i in range(3):
        for j in range(3):
            T[i, j] = Rf[i, j]
    T[0, 3], T[1, 3], T[2, 3] = x, y, z
    return _pose_free(T, local, rad, cub, cyl, params, world, gloc, gR, skip)


def gripper_valid_from_obstacles(obstacles: dict, margin: float = HybridPlannedConfig.gripper_margin
                                 ) -> Callable[[np.ndarray], bool]:
    """A `gripper_valid(T (4, 4)) -> bool` for a scene's obstacle dict (generate.py's `prob.obstacles`)."""
    return GripperChecker(obstacles, margin)


class ArmRepulsion:
    """Smooth obstacle penalty of the arm's sphere model and its gradient in joint space."""

    def __init__(self, obstacles: dict, margin: float):
        from socdiff_jax.check.spheres_check import _fk_tables
        from socdiff_jax.robot import spheres as spheres_mod

        center, radius, frames = spheres_mod._fitted()
        self.tables = _fk_tables()
        self.sframe = np.asarray(frames, np.int64)
        self.env = np.array([panda.FRAME_NAMES[f] != "panda_link0" for f in frames], np.bool_)
        self.scenter, self.srad = np.ascontiguousarray(center, np.float64), np.ascontiguousarray(radius, np.float64)
        self.cub, self.cyl = obstacle_tables(obstacles)
        self.margin = float(margin)
        self._frames = np.zeros((len(panda.FRAME_NAMES), 4, 4))
        self._world = np.zeros((len(frames), 3))
        # `_penalty_and_grad_tail`'s tables, where its premise holds (else `_penalty_and_grad`): joint j's
        # frame, every frame after it a descendant of it (and none before), spheres sorted by frame.
        _, _, jidx, parent = self.tables
        self._jframe = np.array([int(np.flatnonzero(jidx == j)[0]) for j in range(7)], np.int64)
        self._jsphere = np.array([int(np.searchsorted(self.sframe, f)) for f in self._jframe], np.int64)

        def descends(f: int, a: int) -> bool:
            while f >= 0 and f != a:
                f = int(parent[f])
            return f == a

        F = len(jidx)
        self._tail = bool(np.all(np.diff(self.sframe) >= 0)) and all(
            descends(f, int(a)) == (f >= a) for a in self._jframe for f in range(F))
        self._base = np.zeros_like(self._frames)
        self._prefix = np.zeros(len(frames) + 1)

    def __call__(self, q: np.ndarray, eps: float = 1e-5) -> tuple[float, np.ndarray]:
        """q (7,) -> (penalty, gradient (7,))."""
        q = np.ascontiguousarray(q, dtype=np.float64)
        assert q.shape == (7,), q.shape
        g = np.zeros(7)
        if self._tail:
            p = _penalty_and_grad_tail(q, eps, self.tables, self.sframe, self.env, self.scenter, self.srad, self.cub,
                                       self.cyl, self.margin, self._frames, self._world, g, self._jframe,
                                       self._jsphere, self._base, self._prefix)
        else:
            p = _penalty_and_grad(q, eps, self.tables, self.sframe, self.env, self.scenter, self.srad, self.cub,
                                  self.cyl, self.margin, self._frames, self._world, g)
        return float(p), g


# ------------------------------------------------------------------ the gripper planner


def _pose(p: np.ndarray, R: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, p
    return T


@functools.lru_cache(maxsize=1)
def _shoulder() -> np.ndarray:
    """panda_link2's origin (3,), world: fixed for every configuration (one FK, not one per plan)."""
    return _frames_np(np.zeros((1, 7)))[0, panda.FRAME_INDEX["panda_link2"], :3, 3]


def _interp_poses(poses: list, pos_step: float, rot_step: float) -> list:
    """Densify a list of (p (3,), R (3, 3)) with linear / slerp steps no longer than the given ones."""
    out = [poses[0]]
    for (pa, Ra), (pb, Rb) in itertools.pairwise(poses):
        dr = _rotvec(Rb @ Ra.T)
        n = max(1, int(np.ceil(max(np.linalg.norm(pb - pa) / pos_step, np.linalg.norm(dr) / rot_step))))
        for k in range(1, n + 1):
            s = k / n
            out.append((pa + s * (pb - pa), _axis_angle(s * dr) @ Ra))
    return out


def _retreat(p, R, ok: Callable, cfg: HybridPlannedConfig):
    """The nearest valid position (3,) for orientation R (3, 3) backed off from p, or None.

    Directions, in order of preference at each distance: the gripper's -z (out of a pocket
    along the approach), world +z, toward the base axis, then the four horizontal axes (a
    pose under the board above an open drawer gets out sideways or toward the robot).
    """
    toward = -np.array([p[0], p[1], 0.0]) / max(float(np.hypot(p[0], p[1])), 1e-9)
    dirs = [-R[:, 2], np.array([0.0, 0, 1]), toward] + [np.array(v, float) for v in
                                                         ((1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0))]
    if ok(_pose(p, R)):
        return p
    for d in np.arange(cfg.retreat_step, cfg.retreat_max + 1e-9, cfg.retreat_step):
        for u in dirs:
            if ok(_pose(p + d * u, R)):
                return p + d * u
    return None


def plan_gripper_path(
    T_start: np.ndarray,
    T_goal: np.ndarray,
    gripper_valid: Callable[[np.ndarray], bool],
    *,
    fallback_valid: Callable[[np.ndarray], bool] | None = None,
    seed: int | None = None,
    cfg: HybridPlannedConfig = HybridPlannedConfig(),
) -> tuple[list | None, str]:
    """Collision-free right_gripper path between two poses (4, 4): list of (p (3,), R (3, 3)) vertices.

    `fallback_valid` (e.g. the same spheres without the margin) is tried when `gripper_valid`
    admits no valid end near the start or goal or no path: narrow drawers fit the hand only
    without the margin. Returns (vertices or None, how: "straight" | "planned" | "no_path").
    """
    out: tuple = (None, "no_path")
    for valid in (gripper_valid,) + ((fallback_valid,) if fallback_valid is not None else ()):
        out = _plan_gripper_once(T_start, T_goal, valid, seed, cfg)
        if out[0] is not None:
            break
    return out


def _plan_gripper_once(T_start, T_goal, gripper_valid, seed, cfg: HybridPlannedConfig) -> tuple[list | None, str]:
    shoulder = _shoulder()
    lo, hi = np.asarray(cfg.position_low), np.asarray(cfg.position_high)

    def radial(T: np.ndarray) -> float:
        w = T[:3, 3] - _WRIST_OFFSET * T[:3, 2]
        return min(float(np.hypot(T[0, 3], T[1, 3])), float(np.hypot(w[0], w[1])))

    base_r = min(cfg.base_radius, 0.95 * radial(T_start), 0.95 * radial(T_goal))

    def ok(T: np.ndarray) -> bool:
        p = T[:3, 3]
        if np.any(p < lo) or np.any(p > hi):
            return False
        if np.linalg.norm(p - _WRIST_OFFSET * T[:3, 2] - shoulder) > cfg.reach_radius:
            return False
        if radial(T) < base_r:
            return False
        return bool(gripper_valid(T))

    p0, R0 = T_start[:3, 3].copy(), T_start[:3, :3].copy()
    pg, Rg = T_goal[:3, 3].copy(), T_goal[:3, :3].copy()
    a, b = _retreat(p0, R0, ok, cfg), _retreat(pg, Rg, ok, cfg)
    if a is None or b is None:
        return None, "no_path"
    head = [(p0, R0)] if np.linalg.norm(a - p0) > 0 else []
    tail = [(pg, Rg)] if np.linalg.norm(b - pg) > 0 else []
    # Straight first: densely checked, it needs no planner.
    dense = _interp_poses([(a, R0), (b, Rg)], cfg.straight_step, 2 * cfg.straight_step)
    if all(ok(_pose(p, R)) for p, R in dense):
        return head + [(a, R0), (b, Rg)] + tail, "straight"
    checker = gripper_valid if isinstance(gripper_valid, GripperChecker) else None
    params = np.concatenate([lo, hi, shoulder, [cfg.reach_radius, base_r]]).astype(np.float64)
    mid = None
    if cfg.geodesic_first:
        mid = _ompl_geodesic(_pose(a, R0), _pose(b, Rg), ok, seed, cfg, checker, params)
    if mid is None:
        counted = None
        if checker is not None:
            counted = _se3_counted(checker.context(params))  # = checker.state_ok(..., params), counted
        mid = _ompl_se3(_pose(a, R0), _pose(b, Rg), ok, seed, cfg, counted=counted)
    if mid is None:
        return None, "no_path"
    return head + mid + tail, "planned"


def _solve(ob, og, ss, si, count: list, cfg: HybridPlannedConfig) -> bool:
    """Run the configured planner; True when an exact solution exists.

    RRT-Connect stops at its first solution. The optimising planners stop after
    `check_budget` validity checks (so that a fixed seed gives a fixed path whatever the
    machine's speed) or at `time_limit`, whichever comes first.
    """
    from ompl import util as ou

    # "Unable to sample any valid states for goal tree" is a normal failure here: silence it.
    ou.setLogLevel(ou.LogLevel.LOG_NONE)
    try:
        return _solve_quiet(ob, og, ss, si, count, cfg)
    finally:
        ou.setLogLevel(ou.LogLevel.LOG_ERROR)


def _solve_quiet(ob, og, ss, si, count: list, cfg: HybridPlannedConfig) -> bool:
    if cfg.planner == "rrtconnect":
        ss.setPlanner(og.RRTConnect(si))
        ss.solve(cfg.time_limit)
        return bool(ss.haveExactSolutionPath())
    ss.setOptimizationObjective(ob.PathLengthOptimizationObjective(si))
    planner = {"aorrtc": og.AORRTC, "bitstar": og.BITstar, "rrtstar": og.RRTstar}[cfg.planner](si)
    ss.setPlanner(planner)
    budget = count[0] + cfg.check_budget
    ptc = ob.plannerOrTerminationCondition(ob.PlannerTerminationCondition(lambda: count[0] >= budget),
                                           ob.timedPlannerTerminationCondition(cfg.time_limit))
    # OMPL 2.0.1's AORRTC can run on without consulting its termination condition (seen: a merged-cubby
    # geodesic solve past 1,000,000 checks and 25 s against a 50,000-check budget and a 1 s limit, which stalled
    # the data generator's workers). The counting checker then raises once the checks pass twice the budget:
    # a solve that honours the condition stops near the budget and never gets there.
    count[1] = budget + cfg.check_budget
    try:
        ss.solve(ptc)
    except ChecksExhausted:
        pass  # keep what the planner has found (its solutions are complete paths in the problem definition)
    finally:
        count[1] = math.inf
    return bool(ss.haveExactSolutionPath())


class ChecksExhausted(RuntimeError):
    """A planner went on past twice its validity-check budget (`_solve_quiet`): raised by the counting checker."""


def _counted(fn: Callable) -> Callable[[list], Callable]:
    """count -> OMPL validity checker fn, counted in count[0]; ChecksExhausted once count[0] passes count[1] (set
    during a solve). The same shape as `_se3_counted` / `_geodesic_counted`, for checkers of any Python fn."""

    def make(count: list) -> Callable:
        def valid(s) -> bool:
            count[0] += 1
            if count[0] > count[1]:
                raise ChecksExhausted(count[0])
            return fn(s)

        return valid

    return make


def _se3_counted(buf: np.ndarray) -> Callable[[list], Callable]:
    """count -> OMPL SE(3) validity checker of a `GripperChecker.context` buffer that counts its calls:
    one Python frame and one numba call per state (OMPL's hot path)."""

    def make(count: list) -> Callable:
        def valid(s) -> bool:
            count[0] += 1
            if count[0] > count[1]:
                raise ChecksExhausted(count[0])
            r = s.rotation()
            return _se3_ok_ctx(s.getX(), s.getY(), s.getZ(), r.w, r.x, r.y, r.z, buf)

        return valid

    return make


def _geodesic_counted(buf: np.ndarray) -> Callable[[list], Callable]:
    """count -> OMPL (x, y, z, u) validity checker of a `GripperChecker.context` buffer, counted."""

    def make(count: list) -> Callable:
        def valid(s) -> bool:
            count[0] += 1
            if count[0] > count[1]:
                raise ChecksExhausted(count[0])
            return _geodesic_ok_ctx(s[0], s[1], s[2], s[3], buf)

        return valid

    return make


def _simplify(og, si, p, cfg: HybridPlannedConfig) -> None:
    # Iteration-bounded simplification: reproducible for a fixed seed (no time budget).
    ps = og.PathSimplifier(si)
    if cfg.simplify == "max":
        ps.simplifyMax(p)
    else:
        for _ in range(int(cfg.simplify)):
            ps.reduceVertices(p)
            ps.partialShortcutPath(p)
        ps.reduceVertices(p)


def _seeded_ompl(seed: int | None) -> None:
    """Import the OMPL bindings (global_expert's check) and seed its RNG when a seed is given."""
    from socdiff_jax.data.global_expert import _ompl, seed_ompl

    _ompl()
    if seed is not None:
        seed_ompl(seed)


def _position_bounds(ob, dims: int, cfg: HybridPlannedConfig):
    """RealVectorBounds(dims) whose first three are the gripper's position bounds (m)."""
    bounds = ob.RealVectorBounds(dims)
    for i in range(3):
        bounds.setLow(i, float(cfg.position_low[i]))
        bounds.setHigh(i, float(cfg.position_high[i]))
    return bounds


def _solve_path(ob, og, space, ss, counted: Callable[[list], Callable], s0, s1,
                cfg: HybridPlannedConfig) -> list | None:
    """Counted validity checker, motion resolution, start and goal, solve, simplify: the path's states, or None.

    counted: count -> OMPL validity checker that increments count[0] per call (`_counted`, `_se3_counted`,
    `_geodesic_counted`).

    An end the checker rejects cannot be on an exact solution: the planner would only spin until its
    time limit (measured before `_rotvec`'s fix for turns near pi: the geodesic goal was rejected on about 1 in 4
    cubby problems), so that case returns None at once. The next plan
    reseeds OMPL, so skipping the solve changes nothing else."""
    probe = counted([0, math.inf])
    if not (probe(s0) and probe(s1)):
        return None
    count = [0, math.inf]  # checks so far, and the count past which the checker raises ChecksExhausted
    ss.setStateValidityChecker(counted(count))
    si = ss.getSpaceInformation()
    si.setStateValidityCheckingResolution(cfg.ompl_resolution / space.getMaximumExtent())
    ss.setStartAndGoalStates(s0, s1)
    if not _solve(ob, og, ss, si, count, cfg):
        return None
    p = ss.getSolutionPath()
    _simplify(og, si, p, cfg)
    return [p.getState(j) for j in range(p.getStateCount())]


def _ompl_geodesic(T0: np.ndarray, T1: np.ndarray, ok: Callable, seed: int | None, cfg: HybridPlannedConfig,
                   checker: GripperChecker | None, params: np.ndarray):
    """RRT-Connect over (position, progress along the start-goal slerp): the orientation cannot wander.

    State (x, y, z, u), u in [0, L], orientation exp(u / L log(R1 R0^T)) R0, L = geodesic_scale x
    the rotation angle (m / rad): a rotation costs like a translation of L. Returns vertices or None.
    """
    from ompl import base as ob
    from ompl import geometric as og

    _seeded_ompl(seed)
    R0 = np.ascontiguousarray(T0[:3, :3])
    dr = _rotvec(T1[:3, :3] @ R0.T)
    theta = float(np.linalg.norm(dr))
    k = dr / theta if theta > 1e-9 else np.array([0.0, 0.0, 1.0])
    L = max(theta * cfg.geodesic_scale, 1e-3)
    space = ob.RealVectorStateSpace(4)
    bounds = _position_bounds(ob, 4, cfg)
    bounds.setLow(3, 0.0)
    bounds.setHigh(3, L)
    space.setBounds(bounds)
    ss = og.SimpleSetup(space)

    def R_of(u: float) -> np.ndarray:
        return _axis_angle((u / L) * theta * k) @ R0

    if checker is not None:
        # = checker.geodesic_ok(s[0], s[1], s[2], s[3] / L, R0, k, theta, params), one numba call per state
        counted = _geodesic_counted(checker.context(params, R0, k, theta, L))
    else:
        counted = _counted(lambda s: ok(_pose(np.array([s[0], s[1], s[2]]), R_of(s[3]))))
    s0, s1 = space.allocState(), space.allocState()
    for i in range(3):
        s0[i], s1[i] = float(T0[i, 3]), float(T1[i, 3])
    s0[3], s1[3] = 0.0, L
    st = _solve_path(ob, og, space, ss, counted, s0, s1, cfg)
    if st is None:
        return None
    out = [(np.array([s[0], s[1], s[2]]), R_of(s[3])) for s in st]
    out[0], out[-1] = (T0[:3, 3].copy(), R0.copy()), (T1[:3, 3].copy(), T1[:3, :3].copy())
    return out


def _ompl_se3(T0: np.ndarray, T1: np.ndarray, ok: Callable, seed: int | None, cfg: HybridPlannedConfig,
              counted: Callable[[list], Callable] | None = None):
    """RRT-Connect in SE(3) between poses (4, 4) under `ok(T)` (or the equivalent counting checker
    `counted(count)` makes); simplified vertices."""
    from ompl import base as ob
    from ompl import geometric as og

    _seeded_ompl(seed)
    space = ob.SE3StateSpace()
    space.setBounds(_position_bounds(ob, 3, cfg))
    space.setSubspaceWeight(1, float(cfg.rotation_weight))
    ss = og.SimpleSetup(space)

    def to_T(s) -> np.ndarray:
        r = s.rotation()
        return _pose(np.array([s.getX(), s.getY(), s.getZ()]), _quat_to_R(np.array([r.w, r.x, r.y, r.z])))

    def state(T: np.ndarray):
        s = space.allocState()
        s.setXYZ(float(T[0, 3]), float(T[1, 3]), float(T[2, 3]))
        quat = _R_to_quat(T[:3, :3])
        # OMPL's SO(3) bounds check wants a unit norm to 1e-9 (rotmat_to_quat may be float32).
        w, x, y, z = quat / np.linalg.norm(quat)
        r = s.rotation()
        r.w, r.x, r.y, r.z = float(w), float(x), float(y), float(z)
        return s

    st = _solve_path(ob, og, space, ss, counted or _counted(lambda s: ok(to_T(s))), state(T0), state(T1), cfg)
    if st is None:
        return None
    out = [(T[:3, 3].copy(), T[:3, :3].copy()) for T in (to_T(s) for s in st)]
    out[0], out[-1] = (T0[:3, 3].copy(), T0[:3, :3].copy()), (T1[:3, 3].copy(), T1[:3, :3].copy())
    return out


# ------------------------------------------------------------------ the follower's pose error and Jacobian


@numba.njit(cache=True)
def _gripper_rel(q, eps, Tpo, jidx, parent, KK, K, chain, Rt, frames, Ts, Ms, cs):
    """First half of `gripper_error_and_jacobian` in one call: right_gripper poses Ts (8, 4, 4) of q and
    q + eps e_j (only the frames on right_gripper's chain), the rotations Ms (8, 3, 3) whose rotation
    vectors are wanted (row 0: Rt R^T, row 1 + j: R_j R^T) and their (trace - 1) / 2 clipped to [-1, 1]
    into cs (8,): np.arccos of those is taken by numpy (its SIMD arccos is not libm's)."""
    J = np.zeros((4, 4))
    T = np.empty((4, 4))
    Rn = np.empty((3, 3))
    RT = np.empty((3, 3))
    qq = np.empty(7)
    for r in range(8):
        for i in range(7):
            qq[i] = q[i] + eps * (1.0 if r - 1 == i else 0.0)
        for m in range(chain.shape[0]):
            f = chain[m]
            j = jidx[f]
            if j >= 0:
                c, s = np.cos(qq[j]), np.sin(qq[j])
                for a in range(3):
                    for b in range(3):
                        J[a, b] = ((1.0 if a == b else 0.0) + s * K[f, a, b]) + (1.0 - c) * KK[f, a, b]
                J[3, 3] = 1.0
                _mm_fma(Tpo[f], J, T)
            else:
                T[:, :] = Tpo[f]
            p = parent[f]
            if p < 0:
                frames[f] = T
            else:
                _mm_fma(frames[p], T, frames[f])
        Ts[r] = frames[chain[chain.shape[0] - 1]]
    for a in range(3):
        for b in range(3):
            RT[a, b] = Ts[0, b, a]
    for r in range(8):
        if r == 0:
            _mm_fma(Rt, RT, Ms[0])
        else:
            for a in range(3):
                for b in range(3):
                    Rn[a, b] = Ts[r, a, b]
            _mm_fma(Rn, RT, Ms[r])
        M = Ms[r]
        c = ((M[0, 0] + M[1, 1]) + M[2, 2] - 1.0) / 2.0
        cs[r] = -1.0 if c < -1.0 else (1.0 if c > 1.0 else c)  # noqa: FURB136 - np.clip's NaN too


@numba.njit(cache=True)
def _gripper_finish(pt, eps, Ts, Ms, angles, e, Jac, near_pi):
    """Second half: e (6,) and the Jacobian (6, 7) from `_gripper_rel`'s outputs and angles = arccos(cs);
    returns a mask (8,) of the rotations near pi, whose rotation vectors the caller fills in."""
    near = np.zeros(8, np.bool_)
    for a in range(3):
        e[a] = pt[a] - Ts[0, a, 3]
        for j in range(7):
            Jac[a, j] = (Ts[1 + j, a, 3] - Ts[0, a, 3]) / eps
    for r in range(8):
        M, angle = Ms[r], angles[r]
        w0, w1, w2 = M[2, 1] - M[1, 2], M[0, 2] - M[2, 0], M[1, 0] - M[0, 1]
        if angle < 1e-6:
            v0, v1, v2 = 0.5 * w0, 0.5 * w1, 0.5 * w2
        elif angle > near_pi:
            near[r] = True  # hybrid_expert.NEAR_PI: the caller's _rotvec
            continue
        else:
            fac = angle / (2.0 * np.sin(angle))
            v0, v1, v2 = fac * w0, fac * w1, fac * w2
        if r == 0:
            e[3], e[4], e[5] = v0, v1, v2
        else:
            Jac[3, r - 1], Jac[4, r - 1], Jac[5, r - 1] = v0 / eps, v1 / eps, v2 / eps
    return near


class _GripperJacobian:
    """`hybrid_expert.gripper_error_and_jacobian` (the same numbers bit for bit) in two numba calls and
    one numpy arccos, with scratch arrays reused: the follower's hot path."""

    def __init__(self):
        from socdiff_jax.check.spheres_check import _fk_tables

        Tpo, axis, jidx, parent = _fk_tables()
        F = len(jidx)
        chain, f = [], panda.FRAME_INDEX["right_gripper"]
        while f >= 0:
            chain.append(f)
            f = int(parent[f])
        # Parents come before children in the tables, so ascending order is FK order.
        self.chain = np.array(sorted(chain), np.int64)
        assert all(parent[f] < f for f in self.chain)
        self.Tpo, self.jidx, self.parent = np.ascontiguousarray(Tpo), jidx, parent
        self.K, self.KK = np.zeros((F, 3, 3)), np.zeros((F, 3, 3))
        for f in range(F):
            a = axis[f]
            K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
            self.K[f], self.KK[f] = K, K @ K  # as forward_kinematics_np forms them
        self.frames = np.zeros((F, 4, 4))
        self.Ts, self.Ms, self.cs = np.zeros((8, 4, 4)), np.zeros((8, 3, 3)), np.zeros(8)

    def __call__(self, q: np.ndarray, pt: np.ndarray, Rt: np.ndarray, eps: float = 1e-6):
        """q (7,), target (pt (3,), Rt (3, 3)) -> e (6,), J (6, 7), as gripper_error_and_jacobian."""
        q = np.ascontiguousarray(q, dtype=np.float64)
        pt = np.ascontiguousarray(pt, dtype=np.float64)
        Rt = np.ascontiguousarray(Rt, dtype=np.float64)
        _gripper_rel(q, float(eps), self.Tpo, self.jidx, self.parent, self.KK, self.K, self.chain, Rt, self.frames,
                     self.Ts, self.Ms, self.cs)
        e, J = np.empty(6), np.empty((6, 7))
        near = _gripper_finish(pt, float(eps), self.Ts, self.Ms, np.arccos(self.cs), e, J, NEAR_PI)
        if near.any():  # rotations near pi: the reference's own branch
            for r in np.flatnonzero(near):
                v = _rotvec(self.Ms[r].copy())
                if r == 0:
                    e[3:] = v
                else:
                    J[3:, r - 1] = v / eps
        return e, J


@functools.lru_cache(maxsize=1)
def _gripper_jacobian() -> _GripperJacobian:
    return _GripperJacobian()


# ------------------------------------------------------------------ the follower


def track_gripper_path(
    start: np.ndarray,
    targets: list,
    repulsion: ArmRepulsion | None,
    cfg: HybridPlannedConfig = HybridPlannedConfig(),
) -> np.ndarray:
    """DLS IK along gripper targets [(p (3,), R (3, 3))] from start (7,), null space: pull to start and
    obstacle repulsion. Returns the joint path (len(targets), 7), row 0 = start."""
    lo, hi = panda.JOINT_LIMITS[:, 0] + 1e-3, panda.JOINT_LIMITS[:, 1] - 1e-3
    eps = 1e-6
    jacobian = _gripper_jacobian()  # gripper_error_and_jacobian's numbers, in numba
    eye6, eye7, damping = np.eye(6), np.eye(7), cfg.damping**2 * np.eye(6)
    q = np.asarray(start, dtype=np.float64).copy()
    qs = [q.copy()]
    n = len(targets) - 1
    for k in range(1, n + 1):
        pt, Rt = targets[k]
        for it in range(cfg.max_iters_per_step + (3 if k == n else 0)):
            e, J = jacobian(q, pt, Rt, eps)
            if it >= cfg.iters_per_step and np.linalg.norm(e[:3]) < cfg.track_tolerance and \
                    np.linalg.norm(e[3:]) < 10 * cfg.track_tolerance:
                break  # close enough: more iterations only while the error is large
            J_pinv = J.T @ np.linalg.solve(J @ J.T + damping, eye6)
            secondary = cfg.null_gain * (start - q)
            # Joint-limit avoidance: DLS steps into a clipped joint stall the tracking (the
            # main cause of misses measured on generated problems).
            secondary = secondary + cfg.limit_gain * (np.maximum(0.0, cfg.limit_band - (q - lo))
                                                      - np.maximum(0.0, cfg.limit_band - (hi - q)))
            if repulsion is not None:
                pen, g = repulsion(q)
                if pen > 0.0:
                    secondary = secondary - cfg.repulsion_gain * g
            dq = J_pinv @ e + (eye7 - J_pinv @ J) @ secondary
            m = np.max(np.abs(dq))
            if m > cfg.max_joint_step:
                dq *= cfg.max_joint_step / m
            q = np.clip(q + dq, lo, hi)
        qs.append(q.copy())
    return np.stack(qs)


def _smooth(path: np.ndarray, passes: int) -> np.ndarray:
    """3-tap moving average (ends fixed), `passes` times, of a (M, 7) path."""
    path = path.copy()
    for _ in range(passes):
        if len(path) < 3:
            break
        path[1:-1] = 0.25 * path[:-2] + 0.5 * path[1:-1] + 0.25 * path[2:]
    return path


def _resample(path: np.ndarray, horizon: int) -> np.ndarray:
    """(M, 7) -> (horizon, 7), uniform in joint-space arc length (steady steps: small third differences)."""
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    if cum[-1] < 1e-12:
        return np.repeat(path[:1], horizon, axis=0)
    x = np.linspace(0.0, cum[-1], horizon)
    return np.stack([np.interp(x, cum, path[:, j]) for j in range(7)], axis=1)


def plan_hybrid_planned(
    start: np.ndarray,
    goal_position: np.ndarray,
    goal_quat: np.ndarray,
    is_valid: Callable[[np.ndarray], bool],
    *,
    motion_valid: Callable[[np.ndarray, np.ndarray, float], bool] | None = None,
    accept: Callable[[np.ndarray], bool] | None = None,
    obstacles: dict | None = None,
    gripper_valid: Callable[[np.ndarray], bool] | None = None,
    seed: int | None = None,
    cfg: HybridPlannedConfig = HybridPlannedConfig(),
) -> HybridResult:
    """Planned hybrid expert for one problem: start (7,), target right_gripper pose -> (H, 7) trajectory.

    `obstacles` (generate.py's `prob.obstacles` dict) gives both the gripper validity (unless
    `gripper_valid`, pose (4, 4) -> bool, is passed) and the arm's repulsion; with neither, the
    gripper path is straight and the follower has no repulsion (plan_hybrid plus smoothing).
    """
    from socdiff_jax.data import smoothing

    warm_numba()  # outside OMPL's time limits (and this call's times)
    t0 = time.perf_counter()
    start = np.asarray(start, dtype=np.float64)
    assert start.shape == (7,), start.shape
    motion_valid = motion_valid or smoothing.motion_valid_from(is_valid)
    times: dict = {}

    def done(res: HybridResult) -> HybridResult:
        times["total"] = time.perf_counter() - t0
        return res

    if not is_valid(start):
        return done(HybridResult(None, "invalid_start", times=times))
    fallback_valid = None
    if gripper_valid is None and obstacles is not None:
        gripper_valid = GripperChecker(obstacles, cfg.gripper_margin)
        fallback_valid = GripperChecker(obstacles, 0.0) if cfg.gripper_margin > 0 else None
    repulsion = ArmRepulsion(obstacles, cfg.repulsion_margin) if obstacles is not None else None
    T0 = _gripper_T(start[None])[0]
    pg = np.asarray(goal_position, dtype=np.float64)
    Tg = _pose(pg, _quat_to_R(np.asarray(goal_quat, dtype=np.float64)))
    goals = [Tg]
    if cfg.flip_yaw:
        goals = _order_by_wrist_twist(start, T0, [Tg, Tg @ np.diag([-1.0, -1.0, 1.0, 1.0])])
    best, k = None, 0
    for Tgoal in goals:
        res = None
        for _ in range(1 if gripper_valid is None else max(1, cfg.attempts)):
            t1 = time.perf_counter()
            if gripper_valid is None:
                vertices, how = [(T0[:3, 3], T0[:3, :3]), (Tgoal[:3, 3], Tgoal[:3, :3])], "straight"
            else:
                vertices, how = plan_gripper_path(T0, Tgoal, gripper_valid, fallback_valid=fallback_valid,
                                                  seed=None if seed is None else seed + k, cfg=cfg)
            k += 1
            times["gripper_plan"] = times.get("gripper_plan", 0.0) + time.perf_counter() - t1
            times["gripper_planned"] = float(how == "planned")
            times["attempts"] = k
            if vertices is None:
                # RRT-Connect failing within its budget rarely succeeds on a retry: next goal.
                res = HybridResult(None, "no_path", times=times)
                break
            res = _follow(start, vertices, pg, repulsion, motion_valid, accept, times, cfg)
            best = res if best is None or _RANK[res.status] > _RANK[best.status] else best
            if res.waypoints is not None or how == "straight" or res.status in ("miss", "limits"):
                break  # a replan of the same goal would not help a miss / limit hit
        best = res if best is None or _RANK[res.status] > _RANK[best.status] else best
        if best.waypoints is not None:
            break
    if best.waypoints is None and cfg.simple_fallback:
        from socdiff_jax.data.hybrid_expert import plan_hybrid

        simple = plan_hybrid(start, goal_position, goal_quat, is_valid, motion_valid=motion_valid, accept=accept)
        times["simple_fallback"] = 1.0
        if simple.waypoints is not None:
            simple.times = times
            return done(simple)
    return done(best)


def _order_by_wrist_twist(start: np.ndarray, T0: np.ndarray, goals: list) -> list:
    """Goal poses (4, 4) ordered by how far joint 7 would leave its limits to reach them.

    A turn psi of the gripper about its own z (the joint-7 axis) is, for the wrist, q7 += psi:
    the twist part of R0^T Rg predicts q7 at the goal. The two-fold symmetric hand reaches
    either the target or the target turned by pi; the one keeping q7 inside goes first.
    """
    lo, hi = panda.JOINT_LIMITS[6]

    def key(Tg: np.ndarray) -> tuple:
        Rrel = T0[:3, :3].T @ Tg[:3, :3]
        psi = np.arctan2(Rrel[1, 0] - Rrel[0, 1], Rrel[0, 0] + Rrel[1, 1])
        q7 = start[6] + psi
        return (max(0.0, lo - q7, q7 - hi), -min(q7 - lo, hi - q7))

    return sorted(goals, key=key)


#: How far an attempt got through the rules: the reported failure is the furthest one.
_RANK = {"no_path": 0, "miss": 1, "jerk": 2, "limits": 3, "collision": 4, "rejected": 5, "ok": 6}


def _follow(start, vertices, pg, repulsion, motion_valid, accept, times, cfg: HybridPlannedConfig) -> HybridResult:
    """Track gripper vertices from start, resample to the horizon and apply M-pi-nets' rejection rules."""
    targets = _interp_poses(vertices, cfg.position_step, cfg.rotation_step)
    if len(targets) < 10:  # a very short move: at least plan_hybrid's 10 steps
        targets = _interp_poses(vertices, cfg.position_step * len(targets) / 10, cfg.rotation_step * len(targets) / 10)
    t1 = time.perf_counter()
    path = track_gripper_path(start, targets, repulsion, cfg)
    times["track"] = times.get("track", 0.0) + time.perf_counter() - t1
    wp = _resample(_smooth(path, cfg.smooth_passes), cfg.horizon)
    wp[0] = start
    for passes in cfg.jerk_smoothing:
        trial = _smooth(wp, passes)
        if np.max(np.abs(np.diff(trial, n=3, axis=0))) <= cfg.jerk_limit:
            break
    wp = trial
    return judge(wp, pg, motion_valid, accept, times, miss_tolerance=cfg.miss_tolerance, jerk_limit=cfg.jerk_limit,
                 check_step=cfg.check_step)


__all__ = [
    "STATUSES",
    "ArmRepulsion",
    "GripperChecker",
    "HybridPlannedConfig",
    "HybridResult",
    "gripper_spheres",
    "gripper_valid_from_obstacles",
    "obstacle_tables",
    "plan_gripper_path",
    "plan_hybrid_planned",
    "track_gripper_path",
]
