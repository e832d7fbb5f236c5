"""The planner: goal IK, the guided diffusion chain over K samples, final mesh-checked selection.

Stages of `Planner.plan` (timed separately):
  1. goal: a given goal configuration is used as is; a goal pose goes through batched IK
     (`robot.ik.solve_ik`) with EDMP's filter: among successful, distinct solutions keep
     those whose intersection volume (the 9 robot boxes against the raw obstacle AABBs) is
     within `ik_iv_tolerance` (0.0008 m^3) of the lowest, then take the one nearest the start
     (Euclidean joint distance).
  2. chain: `guidance.sample_chain` (jitted once per shape/static config) with the sum of
     costs `costs.sum_of_costs` as J, its gradient from `costs.value_and_guidance_gradient`
     (exact dJ/dq under the paper default cost config), in the model's space.
  3. check: candidates sorted by J at t = 0 (raw obstacles) are mesh-checked
     (`check.MeshChecker.trajectory_valid`, check_trajectory's verdict) in order; the first valid one (env- and
     self-collision-free, within joint limits) is returned. When none of the K passes (or
     `max_checks` run out), the lowest-J candidate is returned with success False.
  4. retry (optional, `PlannerConfig.retry_w`; not the paper's): where none passed, stages 2-3 again at other
     factors of w (and `retry_steps` chain steps), each with its own key, until one passes.
Determinism: the key is split into (ik, chain) keys by name; same key, same plan.
"""
from __future__ import annotations

import dataclasses
import functools
import pathlib
import time

import jax
import jax.numpy as jnp
import numpy as np

from socdiff_jax import costs as costs_lib
from socdiff_jax import diffusion
from socdiff_jax import guidance
from socdiff_jax import transforms

#: Where the shipped default model lives (created by the lead).
DEFAULT_MODEL_DIR = pathlib.Path(__file__).resolve().parent / "assets" / "default_model"


@dataclasses.dataclass(frozen=True)
class PlannerConfig:
    """Planner settings.

    Attributes:
      guidance: GuidanceConfig of the chain (K, w, lam, start, ...).
      costs: costs.CostConfig of J (paper default: the twelve raw volumes summed).
      horizon: H, waypoints per trajectory.
      ik_seeds: IK seeds for a goal pose.
      ik_iv_tolerance: EDMP's IK filter, m^3 above the lowest IV volume.
      check_resolution_rad: interpolation step of the final mesh check.
      max_checks: at most this many candidates are mesh-checked (0: all K).
      ik_mesh_filter: drop IK goal solutions that collide (mesh check, env and self) before
        EDMP's IV filter, as M-pi-nets' IK does (default True; False is EDMP's filter alone).
      shard_problems: in plan_batch, spread the P problems over all local devices (when P is a
        multiple of their number); results are identical to one device.
      obstacle_bucket: pack a scene's real obstacle boxes into ceil(n / obstacle_bucket) *
        obstacle_bucket slots (the max over a plan_batch) instead of the scene's 80 padded ones
        (`costs.compact_obstacles`): the same costs at a fraction of the work, one compile per
        bucket. 0 keeps the padded scene size.
      time_table: compute the U-Net's time projections for all T steps once, before the chain's
        loops (`model.time_projections`), and index one row per step, so the loop body runs no
        time-path kernels (the same values: bit-identical to the in-network path on the CPU, test).
      batch_chain: the chain plan_batch vmaps over its P problems. "while": `guidance.sample_chain`
        (plan()'s own two while loops; members whose detectors fire at different steps make the batch
        run max(T - s_p) + max(s_p) steps). "lockstep": `guidance.sample_chain_lockstep`, one scan of
        T steps, each with the guidance gradient. "auto" (default): lockstep for a dynamic start,
        whose start steps differ per problem, while for fixed starts and "off" (every member starts at
        the same step, so the while loops already move together and skip the gradient before it).
        The same chain either way (same start step; trajectories to float rounding).
      ik_device: where the goal's IK and its IV filter run. "default": the default device (the GPU on a GPU
        machine). "cpu": the host's CPU device, beside a GPU chain: the IK's 30 LM iterations over 64 seeds are
        a while loop of tiny kernels. "auto" (the default): "cpu" where the default backend is an accelerator,
        "default" on a CPU-only machine (where both are the same device). On an H200 (session 33, NOTES row 28)
        P = 16 batches at 32 steps planned 11.5 problems/s with the IK on the CPU against 9.2 on the GPU
        (1.26x), and a lone 32-step plan took 91 against 100 ms. The same solver and filters (goals to float
        rounding across backends, so other draws than "default" on a GPU).
      check_workers: worker processes for a batch's final checks (`check.select.SelectPool`, one problem a
        job; 0: in this process). "auto" (the default): `auto_check_workers`, none on a CPU-only machine (the
        chain needs its cores), else one per usable core but one, at most 8, none below 3 cores; none either
        with a checker_factory. On an H200 (session 34, NOTES row 27) P = 16 batches at 32 steps planned 12.5
        problems/s with 8 workers against 8.5 with the checks here (1.48x in one run, the same choices). The
        same checks and answers; plan() (one problem) always checks here. An int > 0 needs the default
        MeshChecker (no checker_factory). The workers are plain `python -c` processes importing only the check
        (`check.select.SelectPool`), so scripts need no main guard.
      retry_w: second tries, not the paper's (default (): none). Where no candidate passes the final check, the
        chain runs again at w times each factor in turn (same goal, chain key `fold_in(chain key, attempt)`), and
        the first attempt whose check passes is returned; if none passes, the first attempt's result (the
        paper's plan) is, with success False. w is a leaf of the chain's config, so a retry reuses the compiled
        lone chain (plan_batch retries its failed members one by one through it). E.g. (0.25,): on the
        default's v2 failures (H100, session 39, `experiments/results/retry_h100_s39_v2_20261225/`) a retry at
        w / 4 solved 47 of 122 Global, 34 of 59 Both and 33 of 62 Hybrid problems (93.2 / 96.7 / 96.6 -> 95.8 /
        98.6 / 98.4%), a second sample at w (1.0,) 29 / 29 / 18. `PlanResult.attempts` and timings["retry"] say
        what it cost.
      retry_steps: the retries' chain length (0, the default: the first attempt's). S from 2 to the model's T
        respaces them as `Planner.respaced(S)` does (the detector scaled by `GuidanceConfig.with_sample_steps`; a
        second compiled program, built at the first retry), so a retry costs about S / T of the first chain: the
        32-step chain at w solved 42 / 30 / 30 of the same failures (session 39). Needs the first attempt on the
        model's own chain (guidance.sample_steps 0) and retry_w (ValueError otherwise).
    """

    guidance: guidance.GuidanceConfig = dataclasses.field(default_factory=guidance.GuidanceConfig)
    costs: costs_lib.CostConfig = dataclasses.field(default_factory=costs_lib.CostConfig.paper_default)
    horizon: int = 50
    ik_seeds: int = 64
    ik_iv_tolerance: float = 0.0008
    check_resolution_rad: float = 0.05
    max_checks: int = 0
    ik_mesh_filter: bool = True
    shard_problems: bool = True
    obstacle_bucket: int = 8
    time_table: bool = True
    batch_chain: str = "auto"
    ik_device: str = "auto"
    check_workers: int | str = "auto"
    retry_w: tuple[float, ...] = ()
    retry_steps: int = 0

    def __post_init__(self):
        if isinstance(self.retry_steps, bool) or not isinstance(self.retry_steps, int) or self.retry_steps < 0 \
                or self.retry_steps == 1:
            raise ValueError(f"PlannerConfig.retry_steps must be 0 (the first attempt's chain) or >= 2, "
                             f"got {self.retry_steps!r}")
        if self.retry_steps and not self.retry_w:
            raise ValueError("PlannerConfig.retry_steps needs retry_w (the retries' factors of w, e.g. (1.0,))")
        if self.retry_steps and self.guidance.sample_steps:
            raise ValueError(f"PlannerConfig.retry_steps: the first attempt is already respaced "
                             f"(guidance.sample_steps {self.guidance.sample_steps}); retries respace the model's chain")
        if not isinstance(self.retry_w, tuple) or not all(
                isinstance(f, (int, float)) and not isinstance(f, bool) and np.isfinite(f) and f > 0
                for f in self.retry_w):
            raise ValueError(f"PlannerConfig.retry_w must be a tuple of finite factors > 0, got {self.retry_w!r}")
        if self.batch_chain not in BATCH_CHAINS:
            raise ValueError(f"PlannerConfig.batch_chain must be one of {BATCH_CHAINS}, got {self.batch_chain!r}")
        if self.ik_device not in IK_DEVICES:
            raise ValueError(f"PlannerConfig.ik_device must be one of {IK_DEVICES}, got {self.ik_device!r}")
        if self.check_workers != "auto" and (isinstance(self.check_workers, bool)
                                             or not isinstance(self.check_workers, int) or self.check_workers < 0):
            raise ValueError(f"PlannerConfig.check_workers must be \"auto\" or an int >= 0, got {self.check_workers!r}")
        mode = self.guidance.mode
        if mode.startswith("single:"):  # a one-hot of an index past the guides is all zeros: silently unguided
            n = len(self.costs.guides)
            try:
                i = self.guidance.single_guide  # the one reading of "single:I" (GuidanceConfig's)
            except ValueError:
                i = None
            if i is None or not 0 <= i < n:
                raise ValueError(f"GuidanceConfig.mode {mode!r}: the guide index must be an integer 0..{n - 1} "
                                 f"(the cost config's {n} guides)")

    def lockstep_batch(self) -> bool:
        """Does plan_batch run the lockstep chain (batch_chain, with "auto" resolved by the guidance start)."""
        if self.batch_chain == "auto":
            return self.guidance.start == "dynamic"
        return self.batch_chain == "lockstep"


#: PlannerConfig fields the planner's compiled chains read from the planner (`Planner.with_host` keeps them).
CHAIN_FIELDS = ("costs", "horizon", "time_table")
#: PlannerConfig.batch_chain's values.
BATCH_CHAINS = ("auto", "while", "lockstep")
#: PlannerConfig.ik_device's values.
IK_DEVICES = ("auto", "default", "cpu")

#: The most check workers "auto" starts (the count measured on an H200's host, NOTES row 27).
AUTO_CHECK_WORKERS_MAX = 8


def auto_check_workers(platform: str, cores: int) -> int:
    """PlannerConfig.check_workers "auto" on a machine whose default backend is `platform` ("cpu", "gpu", ...)
    with `cores` usable cores: 0 on a CPU-only machine (the chain runs on those cores), else min(8, cores - 1),
    and 0 below 3 cores (one worker beside the planner only moves the checks)."""
    if platform == "cpu" or cores < 3:
        return 0
    return min(AUTO_CHECK_WORKERS_MAX, cores - 1)


def _usable_cores() -> int:
    """The cores this process may run on (its affinity where the OS tells it, else the machine's count)."""
    import os

    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


@dataclasses.dataclass
class PlanResult:
    """Outcome of one plan (numpy values).

    Attributes:
      trajectory: (H, 7) radians, the chosen candidate.
      index: chosen candidate's index into the K samples.
      costs: (K,) J at t = 0 of every candidate.
      start_step: guidance ran at t <= start_step (0: never).
      u_curve: (T,) U_t (index t-1); u_ema_curve: (T,) U~_t.
      success: the chosen candidate passed the mesh check.
      num_checked: candidates mesh-checked.
      goal_q: (7,) goal configuration used.
      goal_from_ik: the goal came from IK; ik_ok: IK found a solution (else the best try).
      timings: seconds per stage: "ik", "chain", "check", "total".
      message: a one-line summary (says when no candidate passed).
      candidates: (K, H, 7) radians, float32, every sample of the chain (what the viewer draws).
      attempts: chains run for this plan (1 + the retries used, `PlannerConfig.retry_w`); the result is the
        passing attempt's (or the first's when none passed), its `w_factor` the factor it ran at (1.0: the first).
    """

    trajectory: np.ndarray
    index: int
    costs: np.ndarray
    start_step: int
    u_curve: np.ndarray
    u_ema_curve: np.ndarray
    success: bool
    num_checked: int
    goal_q: np.ndarray
    goal_from_ik: bool
    ik_ok: bool
    timings: dict
    message: str
    candidates: np.ndarray | None = None
    attempts: int = 1
    w_factor: float = 1.0


#: Cost variants a variant name may end in ("%name"): how the guidance gradient combines the guides.
#: "norm" keeps J (so the detector's U_t and the final ranking) and normalises each EDMP-normalised
#: guide's gradient (`CostConfig.apply_normalization`); "edmp" also applies EDMP's per-guide scales.
COST_VARIANTS = {
    "paper": costs_lib.CostConfig.paper_default,
    "norm": lambda: costs_lib.CostConfig(apply_normalization=True),
    "edmp": costs_lib.CostConfig.edmp,
    # ours, not EDMP's: each obstacle as its own box in its own frame (CostConfig.obstacle_frame, session 26)
    "obb": lambda: costs_lib.CostConfig(obstacle_frame="oriented"),
}


def variant_config(name: str, *, K: int = 500, obstacle_bucket: int = 8, kernel: str = "xla",
                   kernel_slice: int = 16, **guidance_fields) -> PlannerConfig:
    """The PlannerConfig of a named variant "GUIDANCE[%COSTS]", e.g. "dynamic", "fixed:32+gclip:1",
    "dynamic%norm": `guidance.variant(GUIDANCE)` (with `guidance_fields` replaced, e.g. w, lam) and
    `COST_VARIANTS[COSTS]` (default "paper"), computed by `kernel` (CostConfig.kernel, .kernel_slice)."""
    gname, sep, cname = name.partition("%")
    if sep and cname not in COST_VARIANTS:
        raise ValueError(f"unknown cost variant {cname!r} in {name!r} ({', '.join(COST_VARIANTS)})")
    ccfg = COST_VARIANTS[cname or "paper"]().replace(kernel=kernel, kernel_slice=kernel_slice)
    gcfg = guidance.variant(gname, K=K).replace(**guidance_fields)
    return PlannerConfig(guidance=gcfg, costs=ccfg, obstacle_bucket=obstacle_bucket)


def config_intersection_volume(robot, boxes, q: jax.Array, obstacles: costs_lib.ObstacleBoxes,
                               obstacle_frame: str = "world") -> jax.Array:
    """Summed overlap volume (m^3) of the robot boxes at q (7,) with the raw obstacle AABBs -> () (obstacle_frame
    "oriented": with each obstacle's own box, the robot boxes bounded in its frame, as CostConfig's option)."""
    from socdiff_jax.robot import geometry

    if obstacle_frame == "oriented":
        lo, hi = costs_lib.robot_boxes_in_frames(robot, boxes, q[None], obstacles)  # (B, 1, L, 3)
        own = costs_lib.own_boxes(obstacles)
        return costs_lib.paired_overlap_sum(lo[:, 0], hi[:, 0], own.lo, own.hi, own.mask)
    if obstacle_frame != "world":
        raise ValueError(f"obstacle_frame must be one of {costs_lib.OBSTACLE_FRAMES}, got {obstacle_frame!r}")
    lo, hi = geometry.link_box_aabbs(robot, boxes, q)
    v = costs_lib.overlap_volume(lo[:, None], hi[:, None], obstacles.lo[None], obstacles.hi[None])
    return jnp.sum(jnp.where(obstacles.mask[None], v, 0.0))


def select_ik_goal(q: np.ndarray, ok: np.ndarray, iv: np.ndarray, start: np.ndarray, tol: float) -> int:
    """EDMP's filter: among ok rows keep IV <= min + tol, return the index nearest to start."""
    idx = np.nonzero(ok)[0]
    if idx.size == 0:
        return -1
    keep = idx[iv[idx] <= iv[idx].min() + tol]
    return int(keep[np.argmin(np.linalg.norm(q[keep] - start[None], axis=1))])


class PlanningHost:
    """The host side every planner here shares: problem conversion, obstacle packing, the goal's
    IK with the mesh and IV filters, and the final mesh-checked selection.

    `Planner` (guided diffusion) and `chomp.ChompPlanner` inherit it, so both pick goals and
    judge their candidates the same way. A subclass calls `_init_host` in its __init__; the
    methods read self.cfg (a PlannerConfig: ik_seeds, ik_mesh_filter, ik_iv_tolerance,
    obstacle_bucket, max_checks, check_resolution_rad).
    """

    def _init_host(self, cfg: PlannerConfig, checker_factory=None) -> None:
        from socdiff_jax.robot import geometry
        from socdiff_jax.robot.kinematics import load_robot

        self.cfg = cfg
        self.robot = load_robot()
        self.boxes = geometry.link_boxes(self.robot)
        if checker_factory is not None and getattr(cfg, "check_workers", 0) not in (0, "auto"):
            raise ValueError("PlannerConfig.check_workers: the worker processes build MuJoCo MeshCheckers; "
                             "a checker_factory's checkers cannot go with them (set check_workers=0)")
        self._checker_factory = checker_factory
        self._checkers: dict = {}
        self._pool = None
        iv = jax.vmap(lambda q, ob: config_intersection_volume(self.robot, self.boxes, q, ob), in_axes=(0, None))
        self._ik_iv = jax.jit(iv)  # (S, 7), (B',) -> (S,)
        self._ik_iv_batch = jax.jit(jax.vmap(iv))  # (P, S, 7), (P, B') -> (P, S)

        def solve_pose(robot, quat, position, key, num_seeds):  # one goal pose's LM solve from its seeds
            from socdiff_jax.robot import ik

            T = transforms.make_transform(transforms.quat_to_rotmat(quat), position)
            return ik.solve_ik(robot, T, key, num_seeds=num_seeds)

        def ik_batch(quat, position, key, num_seeds):  # goal's IK of P poses, keys as `goal` gets them
            return jax.vmap(lambda qt, ps, k: solve_pose(self.robot, qt, ps, k, num_seeds))(quat, position, key)

        self._ik_batch = jax.jit(ik_batch, static_argnames="num_seeds")

        def ik_one(robot, quat, position, key, obstacles, num_seeds):  # goal's IK, IV and flags in one program
            res = solve_pose(robot, quat, position, key, num_seeds)
            return res.q, res.success & res.distinct, iv(res.q, obstacles)

        self._ik_one = jax.jit(ik_one, static_argnames="num_seeds")

    def _ik_placement(self):
        """(device or None, robot there) of the goal's IK: None and self.robot for ik_device "default" (and for
        "auto" on a CPU-only machine); the first CPU device and a copy of the robot on it (made once) for "cpu"
        (and "auto" beside an accelerator)."""
        where = getattr(self.cfg, "ik_device", "default")
        if where == "auto":
            where = "default" if _default_device().platform == "cpu" else "cpu"
        if where == "default":
            return None, self.robot
        if getattr(self, "_robot_cpu", None) is None:
            cpu = jax.devices("cpu")[0]
            self._robot_cpu = (cpu, jax.device_put(self.robot, cpu))
        return self._robot_cpu

    def _as_problem(self, problem):
        from socdiff_jax.scene import io

        # a spec's arrays stay on the host (numpy leaves): the planner reads them there, and each compiled call
        # takes what it needs (NOTES row 25)
        return io.problem_arrays(problem) if isinstance(problem, io.ProblemSpec) else problem

    def _checker(self, scene):
        # One MuJoCo model per scene and plan call (building one costs 4-9 ms on a CPU, NOTES row 25): the goal's IK
        # filter and the final selection share it. The cache holds the scene itself, so an id
        # is never reused while cached; plan() / plan_batch() empty it on entry.
        hit = self._checkers.get(id(scene))
        if hit is not None and hit[0] is scene:
            return hit[1]
        if self._checker_factory is not None:
            checker = self._checker_factory(scene)
        else:
            from socdiff_jax.check import MeshChecker

            checker = MeshChecker(scene)
        self._checkers[id(scene)] = (scene, checker)
        return checker

    def obstacles(self, scenes) -> costs_lib.ObstacleBoxes:
        """Obstacle AABBs of one scene (B',) or of a list of scenes stacked (P, B'), B' bucketed."""
        one = not isinstance(scenes, (list, tuple))
        # the obstacles' own frames only for costs that read them: otherwise the chain's compiled program (and its
        # cache entries) stay those of world-frame costs
        frames = self.cfg.costs.obstacle_frame == "oriented"
        # on the host, from the scene's numpy arrays (a Problem given with device arrays is fetched once)
        boxes = [costs_lib.obstacle_aabbs(jax.device_get(sc), frames) for sc in ([scenes] if one else scenes)]
        if self.cfg.obstacle_bucket:
            count = max(int(np.sum(np.asarray(b.mask))) for b in boxes)
            size = costs_lib.bucket_size(count, self.cfg.obstacle_bucket)
            boxes = [costs_lib.compact_obstacles(b, size, on_device=False) for b in boxes]
        if one:
            return jax.device_put(boxes[0])
        # stacked on the host and sent in one transfer: a stack on the device would queue behind the chain a
        # previous launch left running, and the CPU IK, which reads these boxes, would wait for it (NOTES row 28)
        return jax.device_put(jax.tree_util.tree_map(lambda *xs: np.stack(xs), *boxes))

    def goal(self, problem, key, obstacles: costs_lib.ObstacleBoxes | None = None) -> tuple[np.ndarray, bool, bool]:
        """Goal configuration (7,) of a Problem, whether IK made it, whether IK succeeded.

        obstacles: the scene's `self.obstacles(problem.scene)` when the caller has them already.
        """
        if bool(problem.has_goal_q):
            return np.asarray(problem.goal_q, np.float64), False, True
        if obstacles is None:
            obstacles = self.obstacles(problem.scene)
        dev, robot = self._ik_placement()
        with _on_device(dev):
            key, obstacles = _put((key, obstacles), dev)
            # one compiled program: the target's transform, the seeds, the LM solve and the IV filter (the
            # transform's 57 eager ops and four dispatches were about 1 ms of host time on a CPU, more on a GPU)
            out = self._ik_one(robot, np.asarray(problem.goal_quat), np.asarray(problem.goal_position), key,
                               obstacles, self.cfg.ik_seeds)
        # the scene's MuJoCo model (the mesh filter's and the final check's), built on the host while the device
        # solves
        self._checker(problem.scene)
        q, ok, iv = jax.device_get(out)
        return self._pick_goal(problem, np.asarray(q, np.float64), np.asarray(ok), np.asarray(iv, np.float64))

    def _pick_goal(self, problem, q: np.ndarray, ok: np.ndarray, iv: np.ndarray) -> tuple[np.ndarray, bool, bool]:
        """The goal among one pose's IK solutions q (S, 7) (ok (S,), IV (S,)): mesh filter, then EDMP's."""
        if self.cfg.ik_mesh_filter and ok.any():
            # M-pi-nets keeps only collision-free IK solutions (env and self): a goal in
            # collision dooms all K candidates at the final check, and the IV filter cannot see
            # self-collisions or contacts the boxes miss. Kept only if some solution passes.
            free = ok & self._checker(problem.scene).configs_valid(q)
            ok = free if free.any() else ok
        i = select_ik_goal(q, ok, iv, np.asarray(problem.start, np.float64), self.cfg.ik_iv_tolerance)
        if i < 0:  # no IK success: the best-ranked try, flagged
            return q[0], True, False
        return q[i], True, True

    def goals(self, problems, keys, obstacles: costs_lib.ObstacleBoxes) -> list[tuple[np.ndarray, bool, bool]]:
        """`goal` of P problems at once: one vmapped IK and one IV call for the batch.

        keys (P, 2) are the per-problem IK keys `goal` would get, obstacles the batch's stacked
        (P, B') boxes. Each answer equals `goal(problems[i], keys[i])` up to float rounding of the
        batched solve; a batch pays one device round trip instead of two per problem. Problems
        with a goal configuration are passed through (their IK rows are computed and ignored,
        so the compiled shape depends on P alone).
        """
        pose = [not bool(p.has_goal_q) for p in problems]
        if not any(pose):
            return [self.goal(p, k) for p, k in zip(problems, keys)]
        ref = problems[pose.index(True)]  # stands in for goal_q problems' unused rows
        quats = np.stack([np.asarray((p if f else ref).goal_quat, np.float64) for p, f in zip(problems, pose)])
        pos = np.stack([np.asarray((p if f else ref).goal_position, np.float64) for p, f in zip(problems, pose)])
        dev, _ = self._ik_placement()
        with _on_device(dev):
            keys, obstacles = _put((keys, obstacles), dev)
            res = self._ik_batch(jnp.asarray(quats), jnp.asarray(pos), jnp.asarray(keys), self.cfg.ik_seeds)
            iv_all = self._ik_iv_batch(res.q, obstacles)
        for p in problems:  # the scenes' MuJoCo models (mesh filter, final check), built while the device solves
            self._checker(p.scene)
        iv_all = np.asarray(iv_all, np.float64)
        q_all, ok_all = np.asarray(res.q, np.float64), np.asarray(res.success & res.distinct)
        return [self._pick_goal(p, q_all[i], ok_all[i], iv_all[i]) if pose[i]
                else (np.asarray(p.goal_q, np.float64), False, True) for i, p in enumerate(problems)]

    def _select(self, scene, trajs: np.ndarray, cost: np.ndarray) -> tuple[int, bool, int]:
        """(index, success, number checked): first mesh-valid candidate in ascending J order
        (`check.select.select_candidate` with this scene's checker)."""
        from socdiff_jax.check import select as check_select

        return check_select.select_candidate(lambda: self._checker(scene), trajs, cost, max_checks=self.cfg.max_checks,
                                             resolution_rad=self.cfg.check_resolution_rad)

    def _select_pool(self):
        """The worker pool of a batch's final checks (`check.select.SelectPool`, made once), or None when
        it resolves to 0 workers (`check_workers_count`)."""
        workers = self.check_workers_count()
        if not workers:
            return None
        if self._pool is None:
            from socdiff_jax.check import select as check_select

            self._pool = check_select.SelectPool(workers)
        return self._pool

    def check_workers_count(self) -> int:
        """The worker processes a batch's final checks use: cfg.check_workers, with "auto" resolved for this
        machine (`auto_check_workers`; 0 with a checker_factory, whose checkers stay in this process)."""
        workers = getattr(self.cfg, "check_workers", 0)
        if workers == "auto":
            if self._checker_factory is not None:
                return 0
            return auto_check_workers(_default_device().platform, _usable_cores())
        return int(workers)

    def close(self) -> None:
        """Stop the final checks' worker processes, if any (a later batch starts them again)."""
        if self._pool is not None:
            self._pool.close()
            self._pool = None


def _on_device(dev):
    """jax.default_device(dev), or no change for None."""
    import contextlib

    return contextlib.nullcontext() if dev is None else jax.default_device(dev)


def _default_device():
    """The device an uncommitted computation runs on: jax.default_device's, else the first device."""
    d = getattr(jax.config, "jax_default_device", None)  # the option jax.default_device sets
    if d is None:
        return jax.devices()[0]
    return jax.devices(d)[0] if isinstance(d, str) else d


def _put(tree, dev):
    """tree on dev (None: as it is)."""
    return tree if dev is None else jax.device_put(tree, dev)


class Planner(PlanningHost):
    """Guided-diffusion planner; jitted chains are cached per (K, H, P) and static config."""

    def __init__(self, model_dir=None, cfg: PlannerConfig | None = None, *, model=None, checker_factory=None):
        """Load the model (default: DEFAULT_MODEL_DIR) unless a checkpoint.LoadedModel is given."""
        if model is None:
            from socdiff_jax import checkpoint

            path = pathlib.Path(model_dir) if model_dir is not None else DEFAULT_MODEL_DIR
            if not (path / checkpoint.CONFIG_FILE).is_file():
                which = "the shipped default model" if model_dir is None else "the model directory"
                raise FileNotFoundError(
                    f"{which} {path} has no {checkpoint.CONFIG_FILE}: train one (`socdiff train`) and pass "
                    f"--model DIR, or install the default model into {DEFAULT_MODEL_DIR}")
            model = checkpoint.load_model(path)
        self.model = model
        self.schedule = model.schedule
        cfg = cfg or PlannerConfig()
        if cfg.retry_steps > int(model.schedule.T):
            raise ValueError(f"PlannerConfig.retry_steps {cfg.retry_steps} exceeds the model's T={int(model.schedule.T)}")
        self._init_host(cfg, checker_factory)
        self._traces = [0]  # `trace_count`: one per trace of the chains (one per compile), shared by `with_host`
        self._chain_jit = jax.jit(self._chain)
        lockstep = functools.partial(self._chain, lockstep=True)
        self._chain_batch_jit = {
            False: jax.jit(jax.vmap(self._chain, in_axes=(None, 0, 0, 0, 0, None))),
            True: jax.jit(jax.vmap(lockstep, in_axes=(None, 0, 0, 0, 0, None))),
        }

    def respaced(self, steps: int) -> Planner:
        """This planner's model and checker on a chain of `steps` denoising steps respaced over the model's T, the
        detector kept on the same noise levels (`GuidanceConfig.with_sample_steps`). steps == T on the default
        chain is this planner itself. ValueError for fewer than 2 steps or more than the model's T."""
        T = int(self.schedule.T)
        if steps > T:
            raise ValueError(f"{steps} chain steps exceeds the model's T={T}")
        if steps < 2:
            raise ValueError(f"{steps} chain steps: must be >= 2")
        if steps == T and not self.cfg.guidance.sample_steps:
            return self
        cfg = dataclasses.replace(self.cfg, guidance=self.cfg.guidance.with_sample_steps(steps, T))
        return Planner(cfg=cfg, model=self.model, checker_factory=self._checker_factory)

    @property
    def trace_count(self) -> int:
        """How many times this planner's chains were traced (one per compile; `evaluate` marks the problems of a
        chunk during which it grew as compiling). Planners made by `with_host` share their chains and this count."""
        return self._traces[0]

    def with_host(self, **changes) -> Planner:
        """This planner with other host-side settings (PlannerConfig fields: the IK, the final check and its
        workers, the obstacle bucket, ...) on the same model and the same compiled chains: a chain compiled by
        either serves both, where a new Planner would compile its own. The chains read the fields in
        `CHAIN_FIELDS` from this planner, so those cannot change (ValueError; build a Planner for other values);
        the guidance config is the chains' argument and may. Both count their traces together (`trace_count`).
        The goal's IK programs are shared too (on one device both use the same executables; another ik_device
        compiles for its inputs' device). Its own checker cache, worker pool and IK placement start empty.
        Unknown fields: TypeError, as dataclasses.replace."""
        fixed = sorted(set(changes) & set(CHAIN_FIELDS))
        if fixed:
            raise ValueError(f"Planner.with_host cannot change {', '.join(fixed)}: the compiled chains read "
                             f"{'it' if len(fixed) == 1 else 'them'}; build a Planner with the new config")
        other = Planner(cfg=dataclasses.replace(self.cfg, **changes), model=self.model,
                        checker_factory=self._checker_factory)
        other._chain_jit, other._chain_batch_jit, other._traces = self._chain_jit, self._chain_batch_jit, self._traces
        # the IK functions close over this planner's robot and boxes: share those with them
        other.robot, other.boxes = self.robot, self.boxes
        other._ik_iv, other._ik_iv_batch = self._ik_iv, self._ik_iv_batch
        other._ik_batch, other._ik_one = self._ik_batch, self._ik_one
        return other

    # ------------------------------------------------------------------ traced
    def _chain(self, params, start_q, goal_q, obstacles, key, gcfg: guidance.GuidanceConfig, lockstep: bool = False):
        """One problem's chain: start_q, goal_q (7,) radians -> ChainResult (lockstep: one scan of T steps,
        `guidance.sample_chain_lockstep`, else `guidance.sample_chain`)."""
        self._traces[0] += 1  # Python side effect: runs only while tracing
        m, ccfg, robot, boxes = self.model, self.cfg.costs, self.robot, self.boxes

        from socdiff_jax import model as model_lib

        schedule, model_t = self.schedule, None  # model_t[i]: the model's timestep at chain step i (0 at 0)
        T = int(schedule.T)
        tau = np.arange(1, T + 1, dtype=np.int32)
        if gcfg.sample_steps:
            schedule, tau = diffusion.respace(m.diffusion_cfg, gcfg.sample_steps)
            model_t = jnp.asarray(np.concatenate([[0], tau]).astype(np.int32))

        def model_step(t):  # chain step -> the model's timestep; the costs take it too (their t = 0 is the end)
            return t if model_t is None else model_t[t]

        if self.cfg.time_table:
            table = model_lib.time_projections(params, m.model_cfg, jnp.asarray(tau))

            def eps_fn(x, t):
                # the chain gives every sample the same step: one row of the table per block
                row = {k: jax.lax.dynamic_slice_in_dim(v, t[0] - 1, 1) for k, v in table.items()}
                return model_lib.apply(params, m.model_cfg, x, t, time_proj=row)
        else:
            def eps_fn(x, t):
                return model_lib.apply(params, m.model_cfg, x, model_step(t))

        def cost_fn(q, t):
            return costs_lib.sum_of_costs(q, obstacles, model_step(t), ccfg, robot, boxes)

        def value_and_grad_fn(q, t):
            return costs_lib.value_and_guidance_gradient(q, obstacles, model_step(t), ccfg, robot, boxes)

        one = gcfg.single_guide  # static under "single:I": every candidate takes this guide

        def guide_cost_fn(q, t, i):
            if one is not None:  # that guide's volume alone (kernel or XLA, as cost_fn) and J beside it; i is `one`
                return costs_lib.guide_cost_and_total(one, q, obstacles, model_step(t), ccfg, robot, boxes)
            # ensemble: the traced index picks the candidate's guide from all volumes, J from the same ones
            return costs_lib.picked_cost_and_total(i, q, obstacles, model_step(t), ccfg, robot, boxes)

        sample = guidance.sample_chain_lockstep if lockstep else guidance.sample_chain
        return sample(
            eps_fn, cost_fn, schedule, m.to_model_space(start_q), m.to_model_space(goal_q), key, gcfg,
            H=self.cfg.horizon, guide_cost_fn=None if gcfg.mode == "sum" else guide_cost_fn,
            unnormalize=m.from_model_space, value_and_grad_fn=value_and_grad_fn, guide_cost_total=True)

    def _result(self, r, idx, ok, n, goal_q, from_ik, ik_ok, timings) -> PlanResult:
        K = r.cost.shape[0]
        cost = np.asarray(r.cost)
        msg = (f"candidate {idx} (J={cost[idx]:.3g}) passed the mesh check after {n} checks"
               if ok else f"none of the {n} checked candidates (of K={K}) passed the mesh check; "
                          f"returning the lowest-J candidate {idx} (J={cost[idx]:.3g}), success False")
        if not ok:
            from socdiff_jax.check import limit_excess, within_limits

            trajs = np.asarray(r.trajectories)
            inside = int(np.sum(within_limits(trajs).all(axis=1)))
            if inside < K:
                far = float(np.nanmax(limit_excess(trajs))) if np.isfinite(trajs).any() else float("nan")
                msg += (f"; {inside} of {K} candidates stay within the joint limits (the farthest goes {far:.3g} rad "
                        "outside): guidance may be overpowering the model here (a later fixed start or a gradient "
                        "cap keeps samples closer)")
        if from_ik and not ik_ok:
            msg += "; IK found no exact goal, used the best try"
        return PlanResult(
            trajectory=np.asarray(r.trajectories[idx], np.float64), index=idx, costs=cost,
            start_step=int(r.start_step), u_curve=np.asarray(r.u_curve), u_ema_curve=np.asarray(r.u_ema_curve),
            success=ok, num_checked=n, goal_q=goal_q, goal_from_ik=from_ik, ik_ok=ik_ok, timings=timings,
            message=msg, candidates=np.asarray(r.trajectories, np.float32))

    def plan(self, problem, key) -> PlanResult:
        """Plan one problem (ProblemSpec or Problem) with PRNG key."""
        t0 = time.perf_counter()
        self._checkers = {}
        problem = self._as_problem(problem)
        key_ik, key_chain = jax.random.split(key)
        obstacles = self.obstacles(problem.scene)  # shared by the IK filter and the chain
        goal_q, from_ik, ik_ok = self.goal(problem, key_ik, obstacles)
        t1 = time.perf_counter()
        r = self._chain_jit(self.model.params, jnp.asarray(problem.start, jnp.float32),
                            jnp.asarray(goal_q, jnp.float32), obstacles, key_chain,
                            guidance.with_traced_start(self.cfg.guidance))
        r = jax.block_until_ready(r)
        t2 = time.perf_counter()
        trajs = np.asarray(r.trajectories, np.float64)
        idx, ok, n = self._select(problem.scene, trajs, np.asarray(r.cost))
        t3 = time.perf_counter()
        timings = {"ik": t1 - t0, "chain": t2 - t1, "check": t3 - t2, "total": t3 - t0}
        out = self._result(r, idx, ok, n, goal_q, from_ik, ik_ok, timings)
        return out if ok else self._retry(problem, out, key_chain, obstacles)

    def _retry(self, problem, first: PlanResult, key_chain, obstacles) -> PlanResult:
        """`first` (a failed plan) or the first retry (`PlannerConfig.retry_w`) whose check passes: the lone chain
        at w times each factor with key fold_in(key_chain, attempt), on first's goal. timings["retry"] holds the
        retries' chain and check seconds (also counted in "total"); `attempts` the chains run."""
        if not self.cfg.retry_w:
            return first
        t0 = time.perf_counter()
        gcfg, S = self.cfg.guidance, self.cfg.retry_steps
        if S:
            gcfg = gcfg.with_sample_steps(S, int(self.schedule.T))
        gcfg = guidance.with_traced_start(gcfg)
        start = jnp.asarray(problem.start, jnp.float32)
        goal = jnp.asarray(first.goal_q, jnp.float32)
        out = first
        for attempt, factor in enumerate(self.cfg.retry_w, start=1):
            r = self._chain_jit(self.model.params, start, goal, obstacles, jax.random.fold_in(key_chain, attempt),
                                gcfg.replace(w=gcfg.w * factor))
            r = jax.block_until_ready(r)
            idx, ok, n = self._select(problem.scene, np.asarray(r.trajectories, np.float64), np.asarray(r.cost))
            if ok:
                out = self._result(r, idx, ok, n, first.goal_q, first.goal_from_ik, first.ik_ok, dict(first.timings))
                out = dataclasses.replace(out, w_factor=float(factor))
                break
        timings = dict(out.timings)
        timings["retry"] = time.perf_counter() - t0
        timings["total"] = first.timings["total"] + timings["retry"]
        steps = f", {S} steps" if S else ""
        msg = out.message + (f" (retry {attempt} of {len(self.cfg.retry_w)}, at {factor:g} w{steps})"
                             if out is not first
                             else f"; {len(self.cfg.retry_w)} retries (at {', '.join(f'{f:g}' for f in self.cfg.retry_w)}"
                                  f" w{steps}) found none either")
        return dataclasses.replace(out, timings=timings, attempts=1 + attempt, message=msg)

    def _shard_problems(self, batch, P: int):
        """Lay the problem axis of the batched inputs over every local device (SPMD by jit).

        Each problem's chain is independent, so jit partitions the vmapped chain along P with no
        communication but the while_loop's `done` test; results equal the one-device run's. Off
        when there is one device, when P is not a multiple of the device count, or by config.
        """
        devices = jax.local_devices()
        if not self.cfg.shard_problems or len(devices) < 2 or P % len(devices):
            return batch
        mesh = jax.sharding.Mesh(np.asarray(devices), ("problems",))
        spec = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("problems"))
        return jax.device_put(batch, spec)

    def plan_batch(self, problems, key) -> list[PlanResult]:
        """Plan P problems with one vmapped chain (one compile per P and bucket); key split P ways."""
        return self.finish_batch(self.launch_batch(problems, key))

    def launch_batch(self, problems, key) -> dict:
        """First half of plan_batch: goals (IK) and the chain, dispatched without waiting for it.

        JAX runs the chain asynchronously, so a caller can do host work (the previous batch's mesh
        checks, `finish_batch`) while the device computes. Returns a handle for `finish_batch`.
        """
        t0 = time.perf_counter()
        problems = [self._as_problem(p) for p in problems]
        P = len(problems)
        if P == 0:
            raise ValueError("plan_batch: no problems")
        checkers: dict = {}
        self._checkers = checkers
        ik_keys, chain_keys = self._batch_keys(key, P)
        obstacles = self.obstacles([p.scene for p in problems])
        goals = self.goals(problems, ik_keys, obstacles)
        t1 = time.perf_counter()
        # stacked on the host, one transfer each (not P small ones and a device-side stack)
        starts = jnp.asarray(np.stack([np.asarray(p.start, np.float32) for p in problems]))
        goal_qs = jnp.asarray(np.stack([np.asarray(g[0], np.float32) for g in goals]))
        starts, goal_qs, obstacles, chain_keys = self._shard_problems((starts, goal_qs, obstacles, chain_keys), P)
        r = self._chain_batch_jit[self.cfg.lockstep_batch()](self.model.params, starts, goal_qs, obstacles, chain_keys,
                                 guidance.with_traced_start(self.cfg.guidance))
        return {"problems": problems, "goals": goals, "result": r, "checkers": checkers, "chain_keys": chain_keys,
                "t0": t0, "t1": t1, "t_launch": time.perf_counter()}

    def _batch_keys(self, key, P: int) -> tuple[jax.Array, jax.Array]:
        """(P,) IK keys and (P,) chain keys of a batch, each problem's (ik, chain) pair split by name as plan's.

        With the IK on the host's CPU (ik_device "cpu") they are split there and the chain keys sent to the
        default device: split on the default device, the keys would queue behind the chain the previous launch
        left running there, and the CPU IK would wait for that chain instead of overlapping it (NOTES row 28).
        The keys are the same bits on every backend (threefry is integer arithmetic)."""
        dev, _ = self._ik_placement()
        if dev is not None:
            key = jax.device_put(key, dev)
        split = jax.vmap(jax.random.split)(jax.random.split(key, P))  # (P, 2, ...): (ik, chain) keys by name
        ik_keys, chain_keys = split[:, 0], split[:, 1]
        if dev is not None:
            chain_keys = jax.device_put(chain_keys, _default_device())
        return ik_keys, chain_keys

    def finish_batch(self, handle: dict) -> list[PlanResult]:
        """Second half of plan_batch: wait for the chain, then mesh-check and select per problem.

        timings["chain"] is the batch's wall time from launch to the results being ready, shared
        out evenly (it includes any host work the caller did in between). With cfg.check_workers the P
        selections run at once in worker processes and timings["check"] is their wall time shared out evenly.
        """
        problems, goals = handle["problems"], handle["goals"]
        P = len(problems)
        r = jax.block_until_ready(handle["result"])
        t2 = time.perf_counter()
        self._checkers = handle["checkers"]
        host = jax.tree_util.tree_map(np.asarray, r)  # one transfer of the whole batch
        t0, t1 = handle["t0"], handle["t1"]
        per = [jax.tree_util.tree_map(lambda a, i=i: a[i], host) for i in range(P)]
        pool = self._select_pool() if P > 1 else None
        if pool is not None:  # all P selections at once in the workers, their wall time shared out evenly
            tc = time.perf_counter()
            answers = pool.select([(p.scene, ri.trajectories, ri.cost) for p, ri in zip(problems, per)],
                                  max_checks=self.cfg.max_checks, resolution_rad=self.cfg.check_resolution_rad)
            check_s = [(time.perf_counter() - tc) / P] * P
        else:
            answers, check_s = [], []
            for p, ri in zip(problems, per):
                tc = time.perf_counter()
                answers.append(self._select(p.scene, np.asarray(ri.trajectories, np.float64), np.asarray(ri.cost)))
                check_s.append(time.perf_counter() - tc)
        out = []
        for i, ri in enumerate(per):
            idx, ok, n = answers[i]
            timings = {"ik": (t1 - t0) / P, "chain": (t2 - t1) / P, "check": check_s[i]}
            timings["total"] = sum(timings.values())
            g = goals[i]
            res = self._result(ri, idx, ok, n, g[0], g[1], g[2], timings)
            if not ok and self.cfg.retry_w:  # one by one through the lone chain, on the member's own chain key
                p = problems[i]
                res = self._retry(p, res, handle["chain_keys"][i], self.obstacles(p.scene))
            out.append(res)
        return out
