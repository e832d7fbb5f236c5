"""CHOMP in joint space on the planner's own sum of costs: the Table 1 baseline (issue #9).

Covariant Hamiltonian optimisation for motion planning (Ratliff et al., ICRA 2009; Zucker et
al., IJRR 2013), written for ONE problem and ONE trajectory, pure and unjitted (`chomp_jit`
and `ChompPlanner` jit at the edge). What differs from the papers is the obstacle term: not
a signed-distance field over body spheres, but exactly the J our diffusion planner is guided
by (`costs.value_and_guidance_gradient`, the twelve EDMP box-overlap volumes summed,
`CostConfig.paper_default()`), so the comparison isolates the optimiser from the cost.

The trajectory xi is (H, D) radians with xi[0] = start and xi[H-1] = goal fixed; the n = H-2
interior waypoints are the variables. Objective

    F(xi) = lambda_smooth * S(xi) + J(xi, t = cost_step),
    S(xi) = sum_{i=0}^{H-2} ||xi[i+1] - xi[i]||^2        (squared finite-difference velocities,
                                                          unit time step between waypoints)

S restricted to the interior is x^T A x + 2 b^T x + c per joint with A = K^T K the (n, n)
tridiagonal matrix [-1, 2, -1] (K: (n+1, n) first differences), so dS/dx = 2 (A x + b).
One CHOMP iteration (the covariant / natural gradient step of Ratliff et al. and Zucker et al.):

    delta = (1 / eta) A^{-1} dF/dx,     x <- clip(x - s * delta, joint limits),
    s = min(1, max_step_rad / max|delta|)

A^{-1} spreads a waypoint's gradient into a smooth bump with zero ends, so each step keeps
the trajectory smooth; on the smoothness term alone it is exactly x <- x - (2 lambda/eta)
(x - x_line), a contraction onto the straight line for 0 < lambda < eta. The step cap s is a
trust region (scaling the whole step keeps its covariant direction): J is a sum of m^3
volumes whose gradient scale varies by orders of magnitude between scenes, and an uncapped
step from a deep penetration would throw waypoints across the workspace. Joint limits are
enforced by clipping (the simplest variant; Zucker et al. use a smooth projection through
A^{-1} instead).

Restarts: R trajectories are optimised side by side (vmapped once): restart 0 starts from
the straight line in joint space, restarts 1..R-1 from the straight line plus smooth noise
drawn from N(0, A^{-1}) per joint (the covariance CHOMP samples from; zero at the
endpoints), scaled so its standard deviation at the most uncertain waypoint is
noise_std_rad, clipped to the limits. Each restart returns its best iterate by (J, then F)
(`keep_best`, default) or its last one. The best restart is the one with the lowest J at t = 0
(raw obstacles: the planner's final ranking), ties broken by F of the returned iterate.

Shapes: H waypoints, D = 7 joints, n = H - 2 interior waypoints, R restarts, N iterations,
B obstacle boxes.
"""
from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from socdiff_jax import costs as costs_lib
from socdiff_jax import planner as planner_lib
from socdiff_jax import transforms
from socdiff_jax.robot import panda

D = panda.DOF


@struct.dataclass
class ChompConfig:
    """CHOMP settings (all static: a new value compiles a new optimiser).

    Defaults and why (tuning subset disjoint from the evaluation problems, 10 per v1 set:
    `experiments/chomp_baseline.py --subset tune`; it solved 29/30 with the defaults and with
    each one-parameter change below, so the choices rest on the reasons given; numbers in
    experiments/results/chomp_baseline/README.md):
      - horizon 50: the planner's H (same trajectory format, same final check).
      - iterations 150 with max_step_rad 0.05: up to 7.5 rad of travel per waypoint, far more
        than any detour needs (50 iterations solved the same tuning problems 4x faster).
      - lambda_smooth 0.1, eta 2.0: 2 lambda / eta = 0.1, so without obstacles a restart's
        noise decays by 0.9 per iteration (1e-7 after 150); J of a colliding straight line is
        0.1 to 10 m^3 summed over the twelve guides and S is 0.01 to 0.4 rad^2, so lambda 0.1
        lets J dominate until the overlap is gone (lambda 1, eta 20 lost one tuning problem).
      - max_step_rad 0.05: the final check's sampling step (0.05 rad), so one update never
        moves a joint further than the check's resolution.
      - cost_step 0: J exactly as the planner ranks its candidates (raw obstacles). Chosen before
        the evaluation; cost_step 1 (EDMP's clearances at t = 1: 0 to 15 cm per guide) tied on
        the tuning subset, and the later reference run on the evaluation problems did worse
        (global 72.5% against 80%).
      - restarts 4, noise_std_rad 0.5: the straight line plus three smooth perturbations of
        0.5 rad std at the middle waypoint (vmapped: about 1.8x the time of one restart on CPU).
      - keep_best True: see the attribute.

    Attributes:
      horizon: H, waypoints including the fixed start and goal (planner: 50).
      iterations: N, CHOMP iterations per restart (no early stop).
      lambda_smooth: weight of S (units of J per rad^2, J in m^3); sets how far the optimum
        may bend away from the straight line to shed overlap volume.
      eta: CHOMP's regulariser; 1/eta is the step size of the covariant update (must exceed
        lambda_smooth so the smoothness part alone contracts).
      max_step_rad: trust region: the largest joint change of one update (rad).
      cost_step: the diffusion step t at which J is evaluated during the optimisation: 0 =
        raw obstacles (J at t = 0, the planner's final ranking cost); t >= 1 inflates the
        obstacles by each guide's clearance / expansion at t (costs.guide_obstacles), which
        gives the optimiser a gradient before the robot boxes touch an obstacle.
      restarts: R, trajectories optimised in parallel (1: the straight line only).
      noise_std_rad: standard deviation (rad) of the restart noise at its widest waypoint.
      keep_best: return each restart's best iterate by (J at cost_step, then F) instead of the
        last one (the CHOMP optimiser of Willow Garage / MoveIt keeps its best iterate too):
        a penalty method's optimum sits at a small J > 0, where J's gradient balances the
        smoothness pull, so later iterates can slide back into a thin overlap.
      costs: the costs.CostConfig of J (paper default: twelve raw volumes, unit weights).
    """

    horizon: int = struct.field(pytree_node=False, default=50)
    iterations: int = struct.field(pytree_node=False, default=150)
    lambda_smooth: float = struct.field(pytree_node=False, default=0.1)
    eta: float = struct.field(pytree_node=False, default=2.0)
    max_step_rad: float = struct.field(pytree_node=False, default=0.05)
    cost_step: int = struct.field(pytree_node=False, default=0)
    restarts: int = struct.field(pytree_node=False, default=4)
    noise_std_rad: float = struct.field(pytree_node=False, default=0.5)
    keep_best: bool = struct.field(pytree_node=False, default=True)
    costs: costs_lib.CostConfig = struct.field(pytree_node=False, default_factory=costs_lib.CostConfig.paper_default)

    def __post_init__(self):
        def need(ok, what):
            if not ok:
                raise ValueError(f"ChompConfig: {what}")

        need(isinstance(self.horizon, int) and self.horizon >= 3,
             f"horizon must be an int >= 3 (start, goal and one free waypoint), got {self.horizon!r}")
        need(isinstance(self.iterations, int) and self.iterations >= 1, f"iterations must be an int >= 1, got {self.iterations!r}")
        need(self.lambda_smooth >= 0, f"lambda_smooth must be >= 0, got {self.lambda_smooth!r}")
        need(self.eta > 0, f"eta must be > 0, got {self.eta!r}")
        need(self.lambda_smooth < self.eta,
             f"lambda_smooth ({self.lambda_smooth!r}) must be < eta ({self.eta!r}): the smoothness step "
             f"x <- x - (2 lambda/eta)(x - line) diverges otherwise")
        need(self.max_step_rad > 0, f"max_step_rad must be > 0, got {self.max_step_rad!r}")
        need(isinstance(self.cost_step, int) and 0 <= self.cost_step <= self.costs.T,
             f"cost_step must be an int in [0, {self.costs.T}], got {self.cost_step!r}")
        need(isinstance(self.restarts, int) and self.restarts >= 1, f"restarts must be an int >= 1, got {self.restarts!r}")
        need(self.noise_std_rad >= 0, f"noise_std_rad must be >= 0, got {self.noise_std_rad!r}")

    def as_dict(self) -> dict:
        """The settings as plain JSON values (costs summarised by name)."""
        return {"horizon": self.horizon, "iterations": self.iterations, "lambda_smooth": self.lambda_smooth,
                "eta": self.eta, "max_step_rad": self.max_step_rad, "cost_step": self.cost_step,
                "restarts": self.restarts, "noise_std_rad": self.noise_std_rad, "keep_best": self.keep_best,
                "costs": "paper_default" if self.costs == costs_lib.CostConfig.paper_default() else repr(self.costs)}


@struct.dataclass
class ChompResult:
    """R optimised restarts of one problem.

    Attributes:
      trajectories: (R, H, D) final trajectories (rad).
      objective: (R, N+1) F at every iterate (index 0: the initial guess, N: the result).
      cost: (R, N+1) J at t = cost_step at every iterate (m^3).
      smoothness: (R, N+1) S at every iterate (rad^2).
      final_cost: (R,) J at t = 0 (raw obstacles) of the returned trajectories.
      final_objective: (R,) F of the returned trajectories.
      best: () int32 restart with the lowest final_cost (ties: lowest objective).
      iteration: (R,) int32 iterate each returned trajectory is (N: the last; less with keep_best).
    """

    trajectories: jax.Array
    objective: jax.Array
    cost: jax.Array
    smoothness: jax.Array
    final_cost: jax.Array
    final_objective: jax.Array
    best: jax.Array
    iteration: jax.Array


# ----------------------------------------------------------------------------- smoothness


def smoothness_matrix(H: int) -> np.ndarray:
    """A = K^T K (n, n), n = H - 2: the Hessian / 2 of S over the interior waypoints (numpy)."""
    n = H - 2
    K = np.zeros((n + 1, n))
    K[np.arange(n), np.arange(n)] = 1.0
    K[np.arange(1, n + 1), np.arange(n)] = -1.0
    return K.T @ K


def smoothness_inverse(H: int) -> np.ndarray:
    """A^{-1} (n, n) in closed form: (A^{-1})_ij = min(i, j) (n + 1 - max(i, j)) / (n + 1), 1-based."""
    n = H - 2
    i = np.arange(1, n + 1)[:, None]
    j = np.arange(1, n + 1)[None, :]
    return np.minimum(i, j) * (n + 1 - np.maximum(i, j)) / (n + 1.0)


def smoothness(traj: jax.Array) -> jax.Array:
    """S = sum of squared finite-difference velocities of traj (H, D) -> () rad^2."""
    v = traj[1:] - traj[:-1]
    return jnp.sum(v * v)


def smoothness_gradient(traj: jax.Array) -> jax.Array:
    """dS/d(interior) = 2 (A x + b) = 2 (2 x_i - x_{i-1} - x_{i+1}): traj (H, D) -> (H-2, D)."""
    return 2.0 * (2.0 * traj[1:-1] - traj[:-2] - traj[2:])


def straight_line(start: jax.Array, goal: jax.Array, H: int) -> jax.Array:
    """Linear interpolation in joint space: start, goal (D,) -> (H, D)."""
    s = jnp.linspace(0.0, 1.0, H, dtype=start.dtype)[:, None]
    return start[None] + s * (goal - start)[None]


def initial_trajectories(start: jax.Array, goal: jax.Array, key: jax.Array, cfg: ChompConfig) -> jax.Array:
    """R initial guesses (R, H, D): the straight line, then R-1 noisy copies (noise ~ A^{-1})."""
    H, R = cfg.horizon, cfg.restarts
    line = straight_line(start, goal, H)
    Ainv = smoothness_inverse(H)
    # Cholesky factor of A^{-1}, scaled so the widest waypoint's std is noise_std_rad.
    L = np.linalg.cholesky(Ainv) * (cfg.noise_std_rad / np.sqrt(Ainv.diagonal().max()))
    z = jax.random.normal(key, (R, H - 2, D), start.dtype)
    noise = transforms.einsum("ij,rjd->rid", jnp.asarray(L, start.dtype), z)
    noise = noise.at[0].set(0.0)  # restart 0 is the plain straight line
    lo, hi = (jnp.asarray(panda.JOINT_LIMITS[:, k], start.dtype) for k in (0, 1))
    interior = jnp.clip(line[None, 1:-1] + noise, lo, hi)
    ends = jnp.broadcast_to(line[None, :1], (R, 1, D)), jnp.broadcast_to(line[None, -1:], (R, 1, D))
    out = jnp.concatenate([ends[0], interior, ends[1]], axis=1)
    assert out.shape == (R, H, D), out.shape
    return out


# ----------------------------------------------------------------------------- optimiser


@struct.dataclass
class ChompState:
    """Carry of the CHOMP iterations (one trajectory).

    Attributes:
      xi: (H, D) current iterate.
      best_xi: (H, D) best iterate so far by (J, F), lexicographically.
      best_J: () its J at t = cost_step; best_F: () its F.
      best_iter: () int32 its iteration (0: the initial guess).
    """

    xi: jax.Array
    best_xi: jax.Array
    best_J: jax.Array
    best_F: jax.Array
    best_iter: jax.Array

    def offer(self, F, J, i) -> ChompState:
        """Keep self.xi as the best if (J, F) < (best_J, best_F) lexicographically."""
        better = (J < self.best_J) | ((J == self.best_J) & (F < self.best_F))
        pick = lambda new, old: jnp.where(better, new, old)
        return self.replace(best_xi=pick(self.xi, self.best_xi), best_J=pick(J, self.best_J),
                            best_F=pick(F, self.best_F), best_iter=pick(jnp.asarray(i, jnp.int32), self.best_iter))


def optimize(init: jax.Array, obstacles: costs_lib.ObstacleBoxes, robot, boxes, cfg: ChompConfig):
    """CHOMP from one initial trajectory init (H, D) -> (xi (H, D), F, J, S each (N+1,), best_iter ()).

    xi is the last iterate, or with cfg.keep_best the iterate with the lowest (J, F).
    """
    H = cfg.horizon
    assert init.shape == (H, D), init.shape
    dtype = init.dtype
    t = jnp.asarray(cfg.cost_step)
    Ainv = jnp.asarray(smoothness_inverse(H), dtype)
    lo, hi = (jnp.asarray(panda.JOINT_LIMITS[:, k], dtype) for k in (0, 1))
    lam, inv_eta, cap = cfg.lambda_smooth, 1.0 / cfg.eta, cfg.max_step_rad

    def evaluate(xi):
        J, gJ = costs_lib.value_and_guidance_gradient(xi, obstacles, t, cfg.costs, robot, boxes)
        S = smoothness(xi)
        g = lam * smoothness_gradient(xi) + gJ[1:-1].astype(dtype)  # (n, D): dF / d interior
        return lam * S + J.astype(dtype), J.astype(dtype), S, g

    def body(state: ChompState, i):
        with jax.named_scope("chomp_step"):
            F, J, S, g = evaluate(state.xi)
            state = state.offer(F, J, i)
            delta = inv_eta * transforms.mm(Ainv, g)  # covariant step: the metric is the smoothness Hessian
            # trust region: scale the whole step (keeps its direction) so no joint moves > cap
            s = cap / jnp.maximum(jnp.max(jnp.abs(delta)), cap)
            interior = jnp.clip(state.xi[1:-1] - s * delta, lo, hi)
            state = state.replace(xi=state.xi.at[1:-1].set(interior))
        return state, (F, J, S)

    inf = jnp.asarray(jnp.inf, dtype)
    state0 = ChompState(xi=init, best_xi=init, best_J=inf, best_F=inf, best_iter=jnp.asarray(0, jnp.int32))
    state, (F, J, S) = jax.lax.scan(body, state0, jnp.arange(cfg.iterations))
    F_end, J_end, S_end, _ = evaluate(state.xi)
    state = state.offer(F_end, J_end, cfg.iterations)
    cat = lambda a, b: jnp.concatenate([a, b[None]])
    if cfg.keep_best:
        return state.best_xi, cat(F, F_end), cat(J, J_end), cat(S, S_end), state.best_iter
    return state.xi, cat(F, F_end), cat(J, J_end), cat(S, S_end), jnp.asarray(cfg.iterations, jnp.int32)


def chomp(start: jax.Array, goal: jax.Array, obstacles: costs_lib.ObstacleBoxes, key: jax.Array, robot, boxes,
          cfg: ChompConfig) -> ChompResult:
    """CHOMP for one problem: start, goal (D,) rad, R restarts from `key` -> ChompResult."""
    assert start.shape == (D,) and goal.shape == (D,), (start.shape, goal.shape)
    inits = initial_trajectories(start, goal, key, cfg)
    xi, F, J, S, it = jax.vmap(lambda x: optimize(x, obstacles, robot, boxes, cfg))(inits)
    J0 = jax.vmap(lambda x: costs_lib.sum_of_costs(x, obstacles, jnp.asarray(0), cfg.costs, robot, boxes))(xi)
    F_ret = jnp.take_along_axis(F, it[:, None], axis=1)[:, 0]  # F of each returned iterate
    best = jnp.lexsort((F_ret, J0))[0].astype(jnp.int32)
    R, N1 = cfg.restarts, cfg.iterations + 1
    assert xi.shape == (R, cfg.horizon, D) and F.shape == (R, N1) and J0.shape == (R,), (xi.shape, F.shape)
    return ChompResult(trajectories=xi, objective=F, cost=J, smoothness=S, final_cost=J0,
                       final_objective=F_ret, best=best, iteration=it)


#: jitted `chomp` (the config is static through its pytree structure: one compile per config and shape).
chomp_jit = jax.jit(chomp)


# ----------------------------------------------------------------------------- planner


class ChompPlanner(planner_lib.PlanningHost):
    """CHOMP with the planner's goal IK and final mesh check: `plan(problem, key) -> PlanResult`.

    Goal, obstacle packing and the final selection are the diffusion planner's own host-side
    methods (`planner.PlanningHost`, shared with `planner.Planner`, so both pick goals and judge
    results the same way): a stored goal configuration is used as is, a goal pose goes through the same
    batched IK with the mesh and EDMP IV filters; the R restarts are mesh-checked in the order
    (J at t = 0, F) and the first valid one is returned, else the best by that order
    with success False. `evaluate.evaluate(problems, ChompPlanner(...), ...)` scores it.
    """

    def __init__(self, cfg: ChompConfig | None = None, planner_cfg=None, *, checker_factory=None):
        """cfg: CHOMP settings; planner_cfg: planner.PlannerConfig for IK, packing and the check."""
        self.chomp_cfg = cfg or ChompConfig()
        pcfg = planner_cfg or planner_lib.PlannerConfig(horizon=self.chomp_cfg.horizon)
        if pcfg.horizon != self.chomp_cfg.horizon:
            raise ValueError(f"ChompPlanner: planner_cfg.horizon {pcfg.horizon} != ChompConfig.horizon "
                             f"{self.chomp_cfg.horizon}")
        self._init_host(pcfg, checker_factory)
        self.trace_count = 0  # incremented while tracing (evaluate marks problems that compiled)
        self._run = jax.jit(self._traced)

    def _traced(self, start, goal, obstacles, key, robot, boxes):
        self.trace_count += 1  # Python side effect: runs only while tracing
        return chomp(start, goal, obstacles, key, robot, boxes, self.chomp_cfg)

    def optimise(self, start, goal_q, obstacles, key) -> ChompResult:
        """The jitted CHOMP of one problem (start, goal (D,) rad), results as numpy arrays."""
        r = self._run(jnp.asarray(start, jnp.float32), jnp.asarray(goal_q, jnp.float32), obstacles, key,
                      self.robot, self.boxes)
        return jax.tree_util.tree_map(np.asarray, jax.block_until_ready(r))

    def plan(self, problem, key):
        """Plan one problem (ProblemSpec or Problem) with PRNG key -> planner.PlanResult."""
        t0 = time.perf_counter()
        self._checkers = {}
        problem = self._as_problem(problem)
        key_ik, key_init = jax.random.split(key)
        obstacles = self.obstacles(problem.scene)
        goal_q, from_ik, ik_ok = self.goal(problem, key_ik, obstacles)
        t1 = time.perf_counter()
        r = self.optimise(problem.start, goal_q, obstacles, key_init)
        t2 = time.perf_counter()
        trajs = np.asarray(r.trajectories, np.float64)
        # rank (J at t = 0, then final F) as one key, so Planner._select's stable sort keeps it
        order = np.lexsort((r.final_objective, r.final_cost))
        rank = np.empty(len(order))
        rank[order] = np.arange(len(order))
        idx, ok, n = self._select(problem.scene, trajs, rank)
        t3 = time.perf_counter()
        cost = np.asarray(r.final_cost, np.float64)
        R = len(cost)
        msg = (f"restart {idx} (J={cost[idx]:.3g}) passed the mesh check after {n} checks" if ok else
               f"none of the {n} checked restarts (of R={R}) passed the mesh check; returning restart {idx} "
               f"(J={cost[idx]:.3g}), success False")
        if from_ik and not ik_ok:
            msg += "; IK found no exact goal, used the best try"
        return planner_lib.PlanResult(
            trajectory=trajs[idx], index=int(idx), costs=cost, start_step=None, u_curve=np.zeros(0),
            u_ema_curve=np.zeros(0), success=bool(ok), num_checked=int(n), goal_q=np.asarray(goal_q, np.float64),
            goal_from_ik=bool(from_ik), ik_ok=bool(ik_ok),
            timings={"ik": t1 - t0, "chain": t2 - t1, "check": t3 - t2, "total": t3 - t0}, message=msg,
            candidates=np.asarray(trajs, np.float32))

    def plan_batch(self, problems, key) -> list:
        """Plan P problems one after another (keys split P ways, as Planner.plan_batch splits them)."""
        keys = jax.random.split(key, len(problems))
        return [self.plan(p, k) for p, k in zip(problems, keys)]
