"""The differentiable AABB sum-of-costs: EDMP's five intersection-volume (IV) and seven
swept-volume (SV) box costs, summed into the guidance cost J.

Specification: /work/shared/reference/edmp_costs.md. Every function here is written for
ONE trajectory (H, 7) and is pure and unjitted; callers vmap over K samples / P problems
(`batched_*` helpers below) and jit at the edge.

Hot-path layout (the planner calls value+grad of J for K = 500 at each of 256 steps):
the world AABBs of the L = 9 robot boxes at the H waypoints are computed ONCE per
trajectory (one FK per waypoint, `robot_aabbs`); the twelve guides differ only in how the
B obstacle boxes are inflated (cheap, (12, B, 3)), so the costs are twelve broadcast
overlap sums over the shared robot boxes (`costs_from_aabbs`), and the gradient goes
back through the FK once (or once per guide, batched, when per-guide normalisation is on).

Time mapping. EDMP's schedules were written for T = 255 with t in 1..255; we use
T = 256 with t in 1..256 (t = 0 is the clean output). Schedules are evaluated at the
continuous EDMP time  t' = 1 + (t - 1) * (255 - 1) / (T - 1)  (t = 1 -> 1, t = T -> 255),
i.e. linear rescaling of the step index, and the piecewise-linear schedules are
interpolated at that non-integer t' (a threshold like "t >= 81" becomes t' >= 81,
i.e. t >= 81.3, so the first step with it is t = 82). At t = 0 (and any t < 1) obstacles
keep their raw sizes: no clearance, no expansion. With `CostConfig(T=255)` t' = t exactly.

Differentiation: reverse mode only (jax.grad / vjp / jacrev). The pairwise overlap sum has
a hand-written VJP (`_overlap_sum`, about 1.8x faster than XLA's autodiff of it on a loaded 2-core CPU), so
forward mode (jvp / jacfwd) through the costs raises.

Shapes: H waypoints, D = 7 joints, L robot boxes, B obstacle boxes, G guides (12), K samples.
"""
from __future__ import annotations

import dataclasses
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from socdiff_jax import transforms
from socdiff_jax.scene.types import Scene

IV = "iv"
SV = "sv"
#: EDMP's guide numbers, in the order of `all_costs` (index 0..11).
GUIDE_IDS = (1, 2, 3, 4, 5, 10, 11, 13, 14, 16, 18, 21)
NUM_GUIDES = len(GUIDE_IDS)


# ----------------------------------------------------------------------------- schedules


@dataclasses.dataclass(frozen=True)
class PiecewiseLinear:
    """Schedule of EDMP time t': `left` for t' < xs[0], linear through (xs, ys), ys[-1] after.

    Attributes:
      xs: breakpoints in EDMP time t' (increasing).
      ys: values at the breakpoints.
      left: value for t' < xs[0] (lets a schedule jump at xs[0], e.g. expansion B).
    """

    xs: tuple
    ys: tuple
    left: float

    @classmethod
    def constant(cls, value: float) -> "PiecewiseLinear":
        """The same value at every step."""
        return cls(xs=(1.0,), ys=(float(value),), left=float(value))

    def __call__(self, t_edmp: jax.Array) -> jax.Array:
        """Value at EDMP time t' (scalar, may be traced)."""
        t_edmp = jnp.asarray(t_edmp)
        dtype = t_edmp.dtype if jnp.issubdtype(t_edmp.dtype, jnp.floating) else jnp.result_type(float)
        return jnp.interp(
            t_edmp.astype(dtype),
            jnp.asarray(self.xs, dtype),
            jnp.asarray(self.ys, dtype),
            left=self.left,
            right=self.ys[-1],
        )

    def numpy(self, t_edmp) -> np.ndarray:
        """Same schedule in numpy (for tests and plots)."""
        t = np.asarray(t_edmp, dtype=np.float64)
        return np.interp(t, self.xs, self.ys, left=self.left, right=self.ys[-1])


ZERO = PiecewiseLinear.constant(0.0)
#: "varying" scale of guides 1-5 and 10: 1.4 + (t' - 1) / 255.
SCALE_VARYING = PiecewiseLinear(xs=(1.0, 256.0), ys=(1.4, 2.4), left=1.4)
#: Guide 5's clearance: 0.01 + 0.14 (t' - 1) / 254.
CLEARANCE_G5 = PiecewiseLinear(xs=(1.0, 255.0), ys=(0.01, 0.15), left=0.01)
#: Guide 10's expansion: 0.4 for t' >= 81, else 0.
EXPANSION_G10 = PiecewiseLinear(xs=(81.0,), ys=(0.4,), left=0.0)
#: Expansion A: 0 for t' <= 21, linear to 0.4 at t' = 150, 0.4 after.
EXPANSION_A = PiecewiseLinear(xs=(21.0, 150.0), ys=(0.0, 0.4), left=0.0)
#: Expansion B: 0 for t' < 21, 0.4 * 10/29 = 0.1379 at t' = 21, linear to 0.4 at t' = 40
#: (EDMP indexes a 30-point linspace(0, 0.4) from its 10th entry; the jump sits at 21).
EXPANSION_B = PiecewiseLinear(xs=(21.0, 40.0), ys=(0.4 * 10.0 / 29.0, 0.4), left=0.0)


@dataclasses.dataclass(frozen=True)
class GuideParams:
    """One of EDMP's twelve guides.

    Attributes:
      guide_id: EDMP's number (1..5, 10, 11, 13, 14, 16, 18, 21).
      kind: IV (robot boxes at waypoints) or SV (swept boxes over segments).
      clearance: c(t'), added to every obstacle side (m).
      expansion: e(t'), minimum obstacle side before clearance (m).
      normalize: n in g <- (1 - n) g + n g / ||g|| (EDMP: 0 or 1).
      scale: EDMP's step size scale(t') for this guide's gradient.
      include_endpoints: count the start and goal waypoints (EDMP: IV no, SV yes).
    """

    guide_id: int
    kind: str
    clearance: PiecewiseLinear
    expansion: PiecewiseLinear
    normalize: float
    scale: PiecewiseLinear
    include_endpoints: bool


def edmp_guides() -> tuple:
    """EDMP's twelve guides in `GUIDE_IDS` order (table of edmp_costs.md)."""
    C = PiecewiseLinear.constant
    iv = lambda gid, c: GuideParams(gid, IV, c, ZERO, 0.0, SCALE_VARYING, False)
    sv = lambda gid, c, e, n, s: GuideParams(gid, SV, c, e, n, s, True)
    return (
        iv(1, C(0.10)),
        iv(2, C(0.05)),
        iv(3, C(0.01)),
        iv(4, C(0.15)),
        iv(5, CLEARANCE_G5),
        sv(10, C(0.06), EXPANSION_G10, 0.0, SCALE_VARYING),
        sv(11, C(0.0), EXPANSION_A, 1.0, C(0.05)),
        sv(13, C(0.0), EXPANSION_A, 1.0, C(0.01)),
        sv(14, C(0.02), EXPANSION_A, 1.0, C(0.1)),
        sv(16, C(0.10), EXPANSION_A, 1.0, C(0.1)),
        sv(18, C(0.05), EXPANSION_B, 1.0, C(0.05)),
        sv(21, C(0.05), EXPANSION_B, 1.0, C(0.1)),
    )


@struct.dataclass
class CostConfig:
    """Which guides make up J and how they are combined (all fields static, hashable).

    J(t) = sum_i weights[i] * (scale_i(t') if apply_scales else 1) * C_i(t), with C_i the
    raw overlap volume (m^3) of guide i. The guidance gradient is
    sum_i weights[i] * (scale_i if apply_scales) * N_i(grad C_i), where N_i is the identity
    unless apply_normalization, then g <- (1 - n_i) g + n_i g / ||g|| per sample.

    Attributes:
      guides: (G,) `GuideParams`, EDMP's table by default.
      weights: (G,) floats; 0 disables a guide (it is then not computed at all).
      apply_scales: multiply each guide by EDMP's scale_i(t').
      apply_normalization: apply EDMP's per-guide gradient normalisation (guarded).
      grad_interior_only: zero the start/goal rows of each guide's gradient before
        normalising (they are re-imposed by inpainting anyway; affects only the norm).
      T: our number of diffusion steps (t in 1..T).
      edmp_T: the T EDMP's schedules were written for.
      kernel: how J and dJ/dtraj are computed (not the per-guide costs): "xla" (jnp, the
        reference), "pallas" (the fused kernel of `costs_kernel`, GPUs), "interpret" (that
        kernel in Pallas's interpreter, for CPU tests) or "auto" (pallas on a GPU, else xla).
        The same sums; only the float summation order differs. On an H200 one plan took 0.74 s
        with pallas against 0.97 s with xla (`benchmarks/results/plan_h200_s4_*`), but the two
        runs' U_t curves of one problem differ at a few unguided steps, which float order alone
        does not explain (on the CPU the interpreted kernel matches XLA exactly), so xla stays
        the default until the GPU kernel is checked on the planner's own inputs.
      kernel_slice: how the kernel sums a guide's obstacle columns (`costs_kernel.weighted_overlap_sum`'s
        width). 16 (the default since session 20): slices of 16 columns in order, the same bits at every
        bucket and 48 columns at 48. 0: one block padded to a power of two, so the last bits depend on the
        obstacle bucket and bucket 48 costs 64 columns (the evaluations of sessions 11-19). On an H200
        (K = 500, `benchmarks/results/bucket_agreement_h200_s20_slice16_20261223.json`) plans at buckets 16
        and 48 were the same bits with 16, and the guided step's value and gradient at bucket 48 took 2.38
        against 2.75 ms (`parts_h200_s20_b48_kernels_20261223.json`). Ignored by the xla path.
      obstacle_frame: where each robot box meets each obstacle. "world" (EDMP's, the default): the robot
        boxes' world AABBs against the obstacles' world AABBs. "oriented" (ours, an option): each obstacle as
        its own box (cuboid; cylinder as its (2r, 2r, h) box) in its own frame, against the AABB of each
        robot box taken in that frame (`robot_boxes_in_frames`). For axis-aligned obstacles the two are the
        same volumes; for a rotated one the world AABB holds space the obstacle does not. The v2 problems
        whose start overlaps the world boxes by more than 10 litres, all dresser scenes, have obstacle AABBs
        of a median 21.5x the obstacles' volume (session 25, `experiments/start_overlap.py`), and those starts
        overlap by a median 17-18 litres in world AABBs, 0.3 litres in the obstacles' frames (session 26,
        `experiments/overlap_subset.py`). Inflation (clearance,
        expansion) applies to the obstacle's own sides. XLA's path only (costs.py), with autodiff through
        the box poses; the IK goal filter keeps world AABBs.
      kernel_skip_dead: the kernel's gradient pass skips, per program, the products of a guide and slice whose
        pairs are all dead (`costs_kernel.weighted_overlap_sum`'s skip_dead; session 35): they add exactly 0, so
        the same J and gradient (the same bits in Pallas's interpreter, test; in a compiled chain up to how
        multiply-adds are contracted), possibly less work where most robot boxes of a block touch no inflated
        obstacle. Off by default until timed on a GPU (`benchmarks/ab_kernel_skip.py`). Ignored by the xla path.
    """

    guides: tuple = struct.field(pytree_node=False, default_factory=edmp_guides)
    weights: tuple = struct.field(pytree_node=False, default=(1.0,) * NUM_GUIDES)
    apply_scales: bool = struct.field(pytree_node=False, default=False)
    apply_normalization: bool = struct.field(pytree_node=False, default=False)
    grad_interior_only: bool = struct.field(pytree_node=False, default=False)
    T: int = struct.field(pytree_node=False, default=256)
    edmp_T: int = struct.field(pytree_node=False, default=255)
    kernel: str = struct.field(pytree_node=False, default="xla")
    kernel_slice: int = struct.field(pytree_node=False, default=16)
    obstacle_frame: str = struct.field(pytree_node=False, default="world")
    kernel_skip_dead: bool = struct.field(pytree_node=False, default=False)

    def __post_init__(self):
        if self.obstacle_frame not in OBSTACLE_FRAMES:
            raise ValueError(f"CostConfig.obstacle_frame must be one of {OBSTACLE_FRAMES}, got {self.obstacle_frame!r}")

    def use_kernel(self) -> str | None:
        """None for XLA's path, else "pallas" or "interpret" (how J and its gradient are computed).
        Obstacles in their own frames (obstacle_frame "oriented") always take XLA's path: the kernel pairs
        world AABBs only."""
        if self.kernel not in ("xla", "pallas", "interpret", "auto"):
            raise ValueError(f"CostConfig.kernel must be xla, pallas, interpret or auto, got {self.kernel!r}")
        if self.obstacle_frame == "oriented":
            return None
        if self.kernel == "auto":
            from socdiff_jax import costs_kernel

            return "pallas" if costs_kernel.available() else None
        return None if self.kernel == "xla" else self.kernel

    @classmethod
    def paper_default(cls) -> "CostConfig":
        """The seed paper's J: all twelve raw volumes summed with unit weights.

        Choices made (the paper does not state them): unit weights; EDMP's per-guide
        scales NOT applied (`apply_scales=False`); EDMP's per-guide gradient
        normalisation NOT applied (`apply_normalization=False`), so the guidance
        gradient is exactly dJ/dtraj; schedules (clearance/expansion) as EDMP's, with
        t' = 1 + (t - 1) * 254 / 255 for T = 256; EDMP's endpoint convention (IV over
        interior waypoints, SV over all 49 segments); full (H, 7) gradient.
        """
        return cls()

    @classmethod
    def edmp(cls) -> "CostConfig":
        """EDMP-style baseline: per-guide scales and guarded per-guide normalisation on."""
        return cls(apply_scales=True, apply_normalization=True)

    def only(self, index: int) -> "CostConfig":
        """The same config with only guide `index` (0..G-1) enabled, weight 1."""
        w = [0.0] * len(self.guides)
        w[index] = 1.0
        return self.replace(weights=tuple(w))

    def active(self) -> tuple:
        """Indices of guides with non-zero weight."""
        return tuple(i for i, w in enumerate(self.weights) if w != 0.0)

    def edmp_time(self, t: jax.Array) -> jax.Array:
        """Our step t (scalar) -> EDMP time t' = 1 + (t - 1) (edmp_T - 1) / (T - 1)."""
        t = jnp.asarray(t)
        dtype = t.dtype if jnp.issubdtype(t.dtype, jnp.floating) else jnp.result_type(float)
        return 1.0 + (t.astype(dtype) - 1.0) * ((self.edmp_T - 1) / (self.T - 1))


#: CostConfig.obstacle_frame's values.
OBSTACLE_FRAMES = ("world", "oriented")


# ----------------------------------------------------------------------------- obstacles


@struct.dataclass
class ObstacleBoxes:
    """World AABBs of a scene's obstacles, padded to a static B.

    Attributes:
      lo: (B, 3) min corner (m); zeros for padding.
      hi: (B, 3) max corner (m); zeros for padding.
      mask: (B,) bool, True for real obstacles; masked boxes add exactly 0.
      rot: (B, 3, 3) each obstacle's rotation (its frame to the world; identity for padding), or None.
      half: (B, 3) each obstacle's own half sides in its frame (zeros for padding), or None. With rot,
        the obstacle itself, centred where its AABB is; CostConfig(obstacle_frame="oriented") needs both.
    """

    lo: jax.Array
    hi: jax.Array
    mask: jax.Array
    rot: jax.Array | None = None
    half: jax.Array | None = None


def _safe_quat(quat: jax.Array) -> jax.Array:
    """(…, 4) quaternions with all-zero (padding) entries replaced by the identity (numpy in, numpy out)."""
    # quat_to_rotmat divides by the norm: a zero padding quaternion would give NaN
    # (and NaN gradients through where), so swap it out before the division.
    xp = transforms._xp(quat)
    nonzero = xp.sum(quat * quat, axis=-1, keepdims=True) > 0
    ident = xp.broadcast_to(xp.asarray([1.0, 0.0, 0.0, 0.0], quat.dtype), quat.shape)
    return xp.where(nonzero, quat, ident)


def obstacle_aabbs(scene: Scene, frames: bool = True) -> ObstacleBoxes:
    """Scene -> ObstacleBoxes (B = C + Y): cuboids, then cylinders as rotated (2r, 2r, h) boxes, with each
    box's own rotation and half sides (for CostConfig(obstacle_frame="oriented")) unless frames is False.

    A Scene of numpy leaves gives numpy boxes, computed on the host with the same operations (the planner's host
    stage: the eager jax form dispatched about 75 small ops a scene; NOTES row 25); jax leaves give jax boxes.
    The two agree to the last bits: numpy's float32 division rounds correctly, XLA:CPU's eager one not always.
    """
    xp = transforms._xp(scene.cuboid_center)
    C = scene.cuboid_center.shape[0]
    Y = scene.cylinder_center.shape[0]
    r = scene.cylinder_radius
    # True bound of the cylinder: (2r, 2r, h); EDMP's (r, r, h) under-covers it.
    y_half = xp.stack([r, r, scene.cylinder_height / 2], axis=-1)
    center = xp.concatenate([scene.cuboid_center, scene.cylinder_center])
    half = xp.concatenate([scene.cuboid_dims / 2, y_half])
    # one rotation per box, for its AABB and (frames) as its own frame: max over the 8 corners of R (+-h) along
    # world axis i is sum_j |R_ij| h_j
    R = transforms.quat_to_rotmat(_safe_quat(xp.concatenate([scene.cuboid_quat, scene.cylinder_quat])))
    reach = transforms.small_matvec(xp.abs(R), half)
    mask = xp.concatenate([scene.cuboid_mask, scene.cylinder_mask]).astype(bool)
    lo = xp.where(mask[:, None], center - reach, 0.0)  # a Python float keeps the float32 dtype (NumPy >= 2)
    hi = xp.where(mask[:, None], center + reach, 0.0)
    assert lo.shape == (C + Y, 3) and mask.shape == (C + Y,), (lo.shape, mask.shape)
    if not frames:
        return ObstacleBoxes(lo=lo, hi=hi, mask=mask)
    rot = xp.where(mask[:, None, None], R, xp.eye(3, dtype=R.dtype))  # identity for padding
    return ObstacleBoxes(lo=lo, hi=hi, mask=mask, rot=rot, half=xp.where(mask[:, None], half, 0.0))


def bucket_size(count: int, multiple: int = 8) -> int:
    """Smallest multiple of `multiple` (at least one multiple) that holds `count` boxes."""
    if multiple < 1:
        raise ValueError(f"bucket_size: multiple must be >= 1, got {multiple}")
    return max(multiple, -(-int(count) // multiple) * multiple)


def compact_obstacles(obstacles: ObstacleBoxes, size: int | None = None, multiple: int = 8, *,
                      on_device: bool = True) -> ObstacleBoxes:
    """Real boxes first, padded to `size` (default: bucket_size of their count): host-side, numpy, then sent
    to the default device in one transfer (on_device False: the numpy boxes, for a caller that stacks several).

    The costs loop over every padded box (masked ones add exactly 0), so a scene padded to
    40 cuboids + 40 cylinders costs 80 boxes whatever it holds; M-pi-nets scenes hold 5 to 35.
    Packing the real boxes into a bucket of B' = ceil(n / multiple) * multiple slots keeps the
    costs' value (the same non-zero terms; only the float summation order may differ) at
    B'/B of the work, with one compiled shape per bucket.
    """
    mask = np.asarray(obstacles.mask, bool)
    assert mask.ndim == 1, mask.shape
    idx = np.flatnonzero(mask)
    B = bucket_size(idx.size, multiple) if size is None else int(size)
    if B < idx.size:
        raise ValueError(f"compact_obstacles: size {B} < {idx.size} real obstacles")
    lo_src, hi_src = np.asarray(obstacles.lo), np.asarray(obstacles.hi)
    lo = np.zeros((B, 3), lo_src.dtype)
    hi = np.zeros((B, 3), hi_src.dtype)
    lo[: idx.size], hi[: idx.size] = lo_src[idx], hi_src[idx]
    m = np.zeros((B,), bool)
    m[: idx.size] = True
    rot = half = None
    if obstacles.rot is not None and obstacles.half is not None:
        rot = np.broadcast_to(np.eye(3, dtype=lo.dtype), (B, 3, 3)).copy()
        half = np.zeros((B, 3), lo.dtype)
        rot[: idx.size], half[: idx.size] = np.asarray(obstacles.rot)[idx], np.asarray(obstacles.half)[idx]
    boxes = ObstacleBoxes(lo=lo, hi=hi, mask=m, rot=rot, half=half)
    return jax.device_put(boxes) if on_device else boxes  # one transfer


def inflate(obstacles: ObstacleBoxes, clearance: jax.Array, expansion: jax.Array) -> ObstacleBoxes:
    """Inflate about each centre: sides = max(sides, expansion) + clearance (scalars)."""
    center = (obstacles.lo + obstacles.hi) / 2
    dims = jnp.maximum(obstacles.hi - obstacles.lo, expansion) + clearance
    return obstacles.replace(lo=center - dims / 2, hi=center + dims / 2)


def guide_obstacles(obstacles: ObstacleBoxes, t: jax.Array, cfg: CostConfig, indices: tuple) -> ObstacleBoxes:
    """Obstacles inflated for each guide in `indices` at step t: lo, hi (G', B, 3), mask (B,)."""
    tp = cfg.edmp_time(t)
    inflating = jnp.asarray(t) >= 1  # t = 0: raw sizes
    los, his = [], []
    for i in indices:
        g = cfg.guides[i]
        c = jnp.where(inflating, g.clearance(tp), 0.0)
        e = jnp.where(inflating, g.expansion(tp), 0.0)
        ob = inflate(obstacles, c.astype(obstacles.lo.dtype), e.astype(obstacles.lo.dtype))
        los.append(ob.lo)
        his.append(ob.hi)
    return ObstacleBoxes(lo=jnp.stack(los), hi=jnp.stack(his), mask=obstacles.mask)


# ----------------------------------------------------------------------------- robot boxes


def robot_aabbs(robot, boxes, traj: jax.Array) -> tuple[jax.Array, jax.Array]:
    """World AABBs of the L robot boxes at every waypoint: traj (H, 7) -> lo, hi (H, L, 3)."""
    from socdiff_jax.robot import geometry  # lazy: geometry is another stage's module

    assert traj.ndim == 2 and traj.shape[1] == 7, traj.shape
    lo, hi = jax.vmap(lambda q: geometry.link_box_aabbs(robot, boxes, q))(traj)
    assert lo.shape == (traj.shape[0], boxes.num_boxes, 3), lo.shape
    return lo, hi


def robot_boxes_in_frames(robot, boxes, traj: jax.Array, obstacles: ObstacleBoxes) -> tuple[jax.Array, jax.Array]:
    """AABBs of the L robot boxes at every waypoint in each obstacle's own frame (origin at its centre):
    traj (H, 7) -> lo, hi (B, H, L, 3). The obstacle b itself is the box [-half_b, half_b] there."""
    from socdiff_jax.robot import geometry  # lazy: geometry is another stage's module

    if obstacles.rot is None or obstacles.half is None:
        raise ValueError("obstacle_frame='oriented' needs ObstacleBoxes with rot and half (costs.obstacle_aabbs)")
    H, L, B = traj.shape[0], boxes.num_boxes, obstacles.mask.shape[0]
    T = jax.vmap(lambda q: geometry.link_box_poses(robot, boxes, q))(traj).reshape(H * L, 4, 4)
    half = jnp.tile(boxes.half_extents.astype(T.dtype), (H, 1))  # (N, 3), N = H L
    Rt = jnp.swapaxes(obstacles.rot, -1, -2).astype(T.dtype)  # (B, 3, 3): world -> obstacle
    c = ((obstacles.lo + obstacles.hi) / 2).astype(T.dtype)  # (B, 3): the obstacles' centres
    # Written component by component on (B, N) arrays, as float32 multiply-adds (a GPU's dot may round to TF32):
    # centre_i = sum_k Rt_ik (p_k - c_k), reach_i = sum_j |sum_k Rt_ik R_kj| half_j. The same products as
    # (B, N, 3, 3) broadcasts of small_mm / small_matvec made the oriented costs' value 6.5x slower on the CPU
    # (minor axes of 3 defeat vectorisation; session 27's bench_costs --frames), and a rank-6 form of them crashed
    # XLA's CPU backend (session 26)
    p = [T[None, :, k, 3] - c[:, k, None] for k in range(3)]
    lo, hi = [], []
    for i in range(3):
        centre = sum(Rt[:, i, k, None] * p[k] for k in range(3))
        reach = sum(jnp.abs(sum(Rt[:, i, k, None] * T[None, :, k, j] for k in range(3))) * half[None, :, j]
                    for j in range(3))
        lo.append(centre - reach)
        hi.append(centre + reach)
    return jnp.stack(lo, -1).reshape(B, H, L, 3), jnp.stack(hi, -1).reshape(B, H, L, 3)


def _robot_boxes(robot, boxes, traj: jax.Array, obstacles: ObstacleBoxes, cfg: CostConfig):
    """The robot boxes the costs pair with the obstacles: world AABBs (H, L, 3) or, with obstacle_frame
    "oriented", AABBs in each obstacle's frame (B, H, L, 3)."""
    if cfg.obstacle_frame == "oriented":
        return robot_boxes_in_frames(robot, boxes, traj, obstacles)
    return robot_aabbs(robot, boxes, traj)


def own_boxes(obstacles: ObstacleBoxes) -> ObstacleBoxes:
    """Each obstacle as the box [-half, half] of its own frame (what `robot_boxes_in_frames` pairs with)."""
    return ObstacleBoxes(lo=-obstacles.half, hi=obstacles.half, mask=obstacles.mask)


# ----------------------------------------------------------------------------- overlap


def overlap_volume(a_lo: jax.Array, a_hi: jax.Array, b_lo: jax.Array, b_hi: jax.Array) -> jax.Array:
    """Intersection volume of AABBs (broadcasting over leading axes): (…, 3) x4 -> (…)."""
    d = jnp.minimum(a_hi, b_hi) - jnp.maximum(a_lo, b_lo)
    # where, not maximum: maximum's gradient at d == 0 is 1/2, which would give touching
    # boxes a non-zero gradient; where gives exactly 0 unless the boxes truly overlap.
    d = jnp.where(d > 0, d, 0.0)
    return d[..., 0] * d[..., 1] * d[..., 2]


def _axis_overlaps(r_lo, r_hi, o_lo, o_hi):
    """Per-axis overlap lengths, clamped, as three (N, B) arrays (axis-major: vectorises over B)."""
    out = []
    for k in range(3):
        d = jnp.minimum(r_hi[:, None, k], o_hi[None, :, k]) - jnp.maximum(r_lo[:, None, k], o_lo[None, :, k])
        out.append(d)
    return out


@jax.custom_vjp
def _overlap_sum(r_lo: jax.Array, r_hi: jax.Array, o_lo: jax.Array, o_hi: jax.Array, o_mask: jax.Array) -> jax.Array:
    """Sum of overlaps of N robot boxes (N, 3) with B obstacles (B, 3), masked -> ()."""
    dx, dy, dz = _axis_overlaps(r_lo, r_hi, o_lo, o_hi)
    # where, not maximum (see overlap_volume): exactly zero value and gradient unless overlapping.
    live = (dx > 0) & (dy > 0) & (dz > 0) & o_mask[None, :]
    return jnp.sum(jnp.where(live, dx * dy * dz, 0.0))


def _overlap_sum_fwd(r_lo, r_hi, o_lo, o_hi, o_mask):
    # Residuals are just the inputs: the backward recomputes the (N, B) pair terms inside
    # fused reductions instead of storing them (they dominate memory at K = 500).
    return _overlap_sum(r_lo, r_hi, o_lo, o_hi, o_mask), (r_lo, r_hi, o_lo, o_hi, o_mask)


def _overlap_sum_bwd(res, ct):
    # Hand-written VJP: XLA's autodiff of min/max/where/prod over (N, B, 3) ran ~18x the
    # forward on CPU. Same semantics as autodiff of `overlap_volume`: a pair contributes
    # only where all three overlaps are > 0; min/max ties split 1/2 : 1/2. Obstacle
    # cotangents are computed too (XLA drops them when unused, e.g. in dJ/dtraj).
    r_lo, r_hi, o_lo, o_hi, o_mask = res
    d = _axis_overlaps(r_lo, r_hi, o_lo, o_hi)
    live = (d[0] > 0) & (d[1] > 0) & (d[2] > 0) & o_mask[None, :]
    g_rl, g_rh, g_ol, g_oh = [], [], [], []
    for k in range(3):
        others = d[(k + 1) % 3] * d[(k + 2) % 3]
        w = jnp.where(live, others, 0.0) * ct  # (N, B): dV/d(overlap length k)
        rh, oh = r_hi[:, None, k], o_hi[None, :, k]
        rl, ol = r_lo[:, None, k], o_lo[None, :, k]
        sel_hi = jnp.where(rh < oh, 1.0, jnp.where(rh == oh, 0.5, 0.0))  # d min(rh, oh) / d rh
        sel_lo = jnp.where(rl > ol, 1.0, jnp.where(rl == ol, 0.5, 0.0))  # d max(rl, ol) / d rl
        g_rh.append(jnp.sum(w * sel_hi, axis=1))
        g_rl.append(-jnp.sum(w * sel_lo, axis=1))
        g_oh.append(jnp.sum(w * (1.0 - sel_hi), axis=0))
        g_ol.append(-jnp.sum(w * (1.0 - sel_lo), axis=0))
    st = lambda xs: jnp.stack(xs, axis=-1)
    return st(g_rl), st(g_rh), st(g_ol), st(g_oh), None


_overlap_sum.defvjp(_overlap_sum_fwd, _overlap_sum_bwd)


def paired_overlap_sum(r_lo: jax.Array, r_hi: jax.Array, o_lo: jax.Array, o_hi: jax.Array, o_mask: jax.Array) -> jax.Array:
    """Sum over b of the overlaps of N robot boxes in obstacle b's frame (B, N, 3) with obstacle b (B, 3) -> ()
    (`_overlap_sum`'s pairs taken along the obstacle axis only). Written as `_overlap_sum` of each obstacle alone,
    vmapped over b, so it takes that hand-written VJP (residuals are the inputs) instead of autodiff's, which stored
    the (B, N, 3) intermediates of min / max / where. With the component-wise frames of `robot_boxes_in_frames`
    (session 27) the oriented value and gradient took 3.1x less time and 2.2x less temporary memory at K = 500 on
    the CPU (`benchmarks/results/costs_cpu_frames_{before,after}_s27_20261224.json`)."""
    return jnp.sum(jax.vmap(_overlap_sum)(r_lo, r_hi, o_lo[:, None], o_hi[:, None], o_mask[:, None]))


def _robot_set(lo: jax.Array, hi: jax.Array, kind: str, include_endpoints: bool) -> tuple[jax.Array, jax.Array]:
    """Boxes a guide tests, flattened: (…, H, L, 3) -> (…, N, 3) (waypoints or swept segments)."""
    if not include_endpoints:
        lo, hi = lo[..., 1:-1, :, :], hi[..., 1:-1, :, :]
    if kind == SV:
        # Swept box of a link over segment k: union AABB of its boxes at k and k + 1.
        lo = jnp.minimum(lo[..., :-1, :, :], lo[..., 1:, :, :])
        hi = jnp.maximum(hi[..., :-1, :, :], hi[..., 1:, :, :])
    shape = lo.shape[:-3] + (lo.shape[-3] * lo.shape[-2], 3)
    return lo.reshape(shape), hi.reshape(shape)


def _guide_groups(cfg: CostConfig, indices: tuple) -> dict:
    """{(kind, include_endpoints): [positions in `indices`]}: the guides that test the same robot boxes."""
    groups: dict = {}
    for pos, i in enumerate(indices):
        g = cfg.guides[i]
        groups.setdefault((g.kind, g.include_endpoints), []).append(pos)
    return groups


def _pick(a: jax.Array, pos: list) -> jax.Array:
    """a[pos] along the first axis as static slices stacked, not a gather with an index array: a
    gather's transpose is a scatter-add, which GPUs run with atomics in no fixed order."""
    return jnp.stack([a[p] for p in pos])


def _costs_for(lo, hi, obstacles: ObstacleBoxes, t, cfg: CostConfig, indices: tuple, per_guide_robot: bool) -> jax.Array:
    """Raw costs of the guides in `indices` -> (len(indices),).

    lo, hi: (H, L, 3) shared robot AABBs, or (len(indices), H, L, 3) with one copy per
    guide when per_guide_robot (so one backward pass yields every guide's gradient); with
    obstacle_frame "oriented", (B, H, L, 3) (or (len(indices), B, H, L, 3)) from `_robot_boxes`.
    """
    oriented = cfg.obstacle_frame == "oriented"
    obs = guide_obstacles(own_boxes(obstacles) if oriented else obstacles, t, cfg, indices)
    out = [None] * len(indices)
    for (kind, endpoints), pos in _guide_groups(cfg, indices).items():
        pick = lambda a: _pick(a, pos)
        o_lo, o_hi = pick(obs.lo), pick(obs.hi)  # (G', B, 3)
        # ((G',) N, 3) robot boxes, or ((G',) B, N, 3) in the obstacles' frames, each paired with every obstacle
        # (_overlap_sum) or with its own frame's obstacle (paired_overlap_sum)
        r_lo, r_hi = _robot_set(pick(lo) if per_guide_robot else lo, pick(hi) if per_guide_robot else hi,
                                kind, endpoints)
        axes = (0, 0, 0, 0, None) if per_guide_robot else (None, None, 0, 0, None)
        vals = jax.vmap(paired_overlap_sum if oriented else _overlap_sum, in_axes=axes)(r_lo, r_hi, o_lo, o_hi, obs.mask)
        for k, p in enumerate(pos):
            out[p] = vals[k]
    return jnp.stack(out)


def _weighted_total(lo, hi, obstacles: ObstacleBoxes, t, cfg: CostConfig, indices: tuple, coef: jax.Array,
                    kernel: str) -> jax.Array:
    """sum_i coef_i C_i through the fused kernel: robot AABBs (H, L, 3) x2, coef (len(indices),) -> ()."""
    from socdiff_jax import costs_kernel

    obs = guide_obstacles(obstacles, t, cfg, indices)
    total = jnp.zeros((), lo.dtype)
    for (kind, endpoints), pos in _guide_groups(cfg, indices).items():
        o_lo, o_hi = costs_kernel.dead_obstacles(_pick(obs.lo, pos), _pick(obs.hi, pos), obs.mask)
        r_lo, r_hi = _robot_set(lo, hi, kind, endpoints)
        total = total + costs_kernel.weighted_overlap_sum(r_lo, r_hi, o_lo, o_hi, _pick(coef, pos), kernel == "interpret",
                                                          cfg.kernel_slice, cfg.kernel_skip_dead)
    return total


def costs_from_aabbs(lo: jax.Array, hi: jax.Array, obstacles: ObstacleBoxes, t: jax.Array, cfg: CostConfig) -> jax.Array:
    """All G raw costs (m^3) from precomputed robot AABBs lo, hi (H, L, 3), or (B, H, L, 3) in the obstacles'
    frames with obstacle_frame "oriented" (`_robot_boxes`) -> (G,)."""
    assert lo.ndim == (4 if cfg.obstacle_frame == "oriented" else 3) and lo.shape[-1] == 3, lo.shape
    return _costs_for(lo, hi, obstacles, t, cfg, tuple(range(len(cfg.guides))), False)


# ----------------------------------------------------------------------------- public costs


def all_costs(traj: jax.Array, obstacles: ObstacleBoxes, t: jax.Array, cfg: CostConfig, robot, boxes) -> jax.Array:
    """The G = 12 raw guide costs (overlap volumes, m^3) of one trajectory (H, 7) at step t -> (G,)."""
    lo, hi = _robot_boxes(robot, boxes, traj, obstacles, cfg)
    return costs_from_aabbs(lo, hi, obstacles, t, cfg)


def single_cost(index: int, traj: jax.Array, obstacles: ObstacleBoxes, t: jax.Array, cfg: CostConfig, robot, boxes) -> jax.Array:
    """Raw cost of guide `index` (0..G-1, static) of one trajectory -> ()."""
    lo, hi = _robot_boxes(robot, boxes, traj, obstacles, cfg)
    return _costs_for(lo, hi, obstacles, t, cfg, (index,), False)[0]


def guide_coefficients(t: jax.Array, cfg: CostConfig, indices: tuple) -> jax.Array:
    """Per-guide multiplier of the guides in `indices`: weight (times scale(t') if apply_scales)."""
    tp = cfg.edmp_time(t)
    coef = []
    for i in indices:
        c = jnp.asarray(cfg.weights[i], jnp.result_type(float))
        if cfg.apply_scales:
            c = c * cfg.guides[i].scale(tp)
        coef.append(c)
    return jnp.stack(coef)


def combine_costs(vals: jax.Array, t: jax.Array, cfg: CostConfig) -> jax.Array:
    """J = sum_i w_i (scale_i) C_i from all G raw costs (G,) (`all_costs`) at step t -> (): `sum_of_costs`'s
    value, in XLA's float order."""
    idx = cfg.active()
    if not idx:
        return jnp.zeros((), vals.dtype)
    return jnp.sum(guide_coefficients(t, cfg, idx).astype(vals.dtype) * vals[jnp.asarray(idx)])


def _weighted_costs(lo, hi, obstacles: ObstacleBoxes, t, cfg: CostConfig, indices: tuple, coef: jax.Array) -> jax.Array:
    """sum_i coef_i C_i over the guides in `indices` from robot AABBs (`_robot_boxes`): through the fused kernel when
    cfg.use_kernel(), else XLA's path -> ()."""
    kernel = cfg.use_kernel()
    if kernel is not None:
        return _weighted_total(lo, hi, obstacles, t, cfg, indices, coef, kernel)
    return jnp.sum(coef * _costs_for(lo, hi, obstacles, t, cfg, indices, False))


def _total_from_aabbs(lo: jax.Array, hi: jax.Array, obstacles: ObstacleBoxes, t: jax.Array, cfg: CostConfig) -> jax.Array:
    """J = sum_i w_i (scale_i) C_i from the robot AABBs of one trajectory (`_robot_boxes`) -> ()."""
    idx = cfg.active()
    if not idx:
        return jnp.zeros((), lo.dtype)
    return _weighted_costs(lo, hi, obstacles, t, cfg, idx, guide_coefficients(t, cfg, idx).astype(lo.dtype))


def sum_of_costs(traj: jax.Array, obstacles: ObstacleBoxes, t: jax.Array, cfg: CostConfig, robot, boxes) -> jax.Array:
    """J = sum_i w_i (scale_i) C_i of one trajectory (H, 7) at step t -> ()."""
    if not cfg.active():
        return jnp.zeros((), traj.dtype)
    lo, hi = _robot_boxes(robot, boxes, traj, obstacles, cfg)
    return _total_from_aabbs(lo, hi, obstacles, t, cfg)


def picked_cost_and_total(i: jax.Array, traj: jax.Array, obstacles: ObstacleBoxes, t: jax.Array, cfg: CostConfig,
                          robot, boxes) -> tuple[jax.Array, jax.Array]:
    """(raw cost C_i of guide i, a traced () int index, J) of one trajectory (H, 7) at step t: all G volumes from one
    FK, guide i picked by a one-hot dot (not an index: an index's transpose is a scatter-add, not bit-reproducible on
    GPUs), and J combined from the same volumes (XLA's float order) as an aux output, so a guided step's U_t needs
    no second pass of the costs. The ensemble's guide cost (a different guide per candidate)."""
    vals = all_costs(traj, obstacles, t, cfg, robot, boxes)
    return transforms.mm(jax.nn.one_hot(i, vals.shape[0], dtype=vals.dtype), vals), combine_costs(vals, t, cfg)


def guide_cost_and_total(index: int, traj: jax.Array, obstacles: ObstacleBoxes, t: jax.Array, cfg: CostConfig,
                         robot, boxes) -> tuple[jax.Array, jax.Array]:
    """(raw cost C_index of guide `index` (0..G-1, static), J) of one trajectory (H, 7) at step t, sharing one FK:
    guidance mode "single:I"'s cost, with `sum_of_costs`'s value beside it (for U_t and the selection; under
    value_and_grad(has_aux=True) only C_index is differentiated). Guide I alone is a twelfth of the pair work of
    all twelve; through the kernel (coefficient 1) when cfg.use_kernel(), so its float order is the kernel's."""
    if not 0 <= index < len(cfg.guides):
        raise ValueError(f"guide index {index} is outside 0..{len(cfg.guides) - 1}")
    lo, hi = _robot_boxes(robot, boxes, traj, obstacles, cfg)
    c = _weighted_costs(lo, hi, obstacles, t, cfg, (index,), jnp.ones((1,), lo.dtype))
    return c, _total_from_aabbs(lo, hi, obstacles, t, cfg)


def normalize_gradient(g: jax.Array, n: float) -> jax.Array:
    """g <- (1 - n) g + n g / ||g|| over the whole array; a zero g gives zero, never NaN."""
    if n == 0.0:
        return g
    sq = jnp.sum(g * g)
    # Double where: 1/sqrt(sq) is inf at sq = 0 and its derivative NaN, which a single
    # where would still propagate into gradients (0 * inf = NaN). Feed a safe 1 instead
    # of 0 into the sqrt, then select 0 for the zero-gradient case.
    safe_sq = jnp.where(sq > 0, sq, 1.0)
    inv = jnp.where(sq > 0, jax.lax.rsqrt(safe_sq), 0.0)
    return (1.0 - n) * g + n * g * inv


def value_and_guidance_gradient(
    traj: jax.Array, obstacles: ObstacleBoxes, t: jax.Array, cfg: CostConfig, robot, boxes
) -> tuple[jax.Array, jax.Array]:
    """(J (), guidance gradient (H, 7)) of one trajectory, sharing FK and AABBs.

    Without `cfg.apply_normalization` the gradient is exactly dJ/dtraj (one backward pass
    through the FK). With it, each guide's gradient is taken separately (one batched
    backward pass, G cotangents), normalised per guide, then combined with the weights.
    """
    H = traj.shape[0]
    assert traj.shape == (H, 7), traj.shape
    idx = cfg.active()
    if not idx:
        return jnp.zeros((), traj.dtype), jnp.zeros_like(traj)
    (lo, hi), vjp = jax.vjp(lambda x: _robot_boxes(robot, boxes, x, obstacles, cfg), traj)
    coef = guide_coefficients(t, cfg, idx).astype(lo.dtype)
    normalising = cfg.apply_normalization and any(cfg.guides[i].normalize != 0.0 for i in idx)
    row_mask = jnp.ones((H, 1), traj.dtype).at[0].set(0).at[-1].set(0)
    if not normalising:
        def J_of(lo_, hi_):
            return _weighted_costs(lo_, hi_, obstacles, t, cfg, idx, coef)

        J, (glo, ghi) = jax.value_and_grad(J_of, argnums=(0, 1))(lo, hi)
        (g,) = vjp((glo, ghi))
        if cfg.grad_interior_only:
            g = g * row_mask
        return J, g
    G = len(idx)
    lo_g = jnp.broadcast_to(lo, (G,) + lo.shape)
    hi_g = jnp.broadcast_to(hi, (G,) + hi.shape)

    def total(lo_, hi_):
        # Each guide sees its own copy of the robot boxes, so d total / d copy_i = dC_i.
        vals = _costs_for(lo_, hi_, obstacles, t, cfg, idx, True)
        return jnp.sum(vals), vals

    (_, vals), (glo, ghi) = jax.value_and_grad(total, argnums=(0, 1), has_aux=True)(lo_g, hi_g)
    (g_each,) = jax.vmap(vjp)((glo, ghi))  # (G, H, 7)
    if cfg.grad_interior_only:
        g_each = g_each * row_mask
    g = jnp.zeros_like(traj)
    for k, i in enumerate(idx):
        gi = g_each[k]
        if cfg.apply_normalization:
            gi = normalize_gradient(gi, float(cfg.guides[i].normalize))
        g = g + coef[k] * gi
    return jnp.sum(coef * vals), g


def guidance_gradient(traj: jax.Array, obstacles: ObstacleBoxes, t: jax.Array, cfg: CostConfig, robot, boxes) -> jax.Array:
    """Guidance gradient (H, 7) of one trajectory: dJ/dtraj, or the normalised per-guide combination."""
    return value_and_guidance_gradient(traj, obstacles, t, cfg, robot, boxes)[1]


cost_grad = guidance_gradient  # name used in docs/dev/interfaces.md


def guide_gradients(traj: jax.Array, obstacles: ObstacleBoxes, t: jax.Array, cfg: CostConfig, robot, boxes) -> jax.Array:
    """Raw gradient of each of the G guides (unweighted, unnormalised): (G, H, 7)."""
    G = len(cfg.guides)
    idx = tuple(range(G))
    (lo, hi), vjp = jax.vjp(lambda x: _robot_boxes(robot, boxes, x, obstacles, cfg), traj)
    lo_g = jnp.broadcast_to(lo, (G,) + lo.shape)
    hi_g = jnp.broadcast_to(hi, (G,) + hi.shape)
    glo, ghi = jax.grad(lambda a, b: jnp.sum(_costs_for(a, b, obstacles, t, cfg, idx, True)), argnums=(0, 1))(lo_g, hi_g)
    return jax.vmap(vjp)((glo, ghi))[0]


# ----------------------------------------------------------------------------- batching


def _over_k(fn: Callable) -> Callable:
    return jax.vmap(fn, in_axes=(0, None, None, None, None, None))


def batched_costs(trajs, obstacles, t, cfg, robot, boxes) -> jax.Array:
    """all_costs over K samples: trajs (K, H, 7) -> (K, G). Unjitted; jit at the caller."""
    return _over_k(all_costs)(trajs, obstacles, t, cfg, robot, boxes)


def batched_sum_of_costs(trajs, obstacles, t, cfg, robot, boxes) -> jax.Array:
    """sum_of_costs over K samples: (K, H, 7) -> (K,)."""
    return _over_k(sum_of_costs)(trajs, obstacles, t, cfg, robot, boxes)


def batched_value_and_gradient(trajs, obstacles, t, cfg, robot, boxes) -> tuple[jax.Array, jax.Array]:
    """value_and_guidance_gradient over K samples: (K, H, 7) -> (K,), (K, H, 7)."""
    return _over_k(value_and_guidance_gradient)(trajs, obstacles, t, cfg, robot, boxes)


def batched_guidance_gradient(trajs, obstacles, t, cfg, robot, boxes) -> jax.Array:
    """guidance_gradient over K samples: (K, H, 7) -> (K, H, 7)."""
    return _over_k(guidance_gradient)(trajs, obstacles, t, cfg, robot, boxes)
