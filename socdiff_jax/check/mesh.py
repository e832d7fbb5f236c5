"""MuJoCo CPU mesh collision checking of configurations and trajectories (the final check).

A configuration is in collision when MuJoCo's narrow phase (margin 0) reports a contact
with penetration `dist < 0` between an allowed geom pair (see `mujoco_model`).
"""
from __future__ import annotations

import dataclasses
import functools

import mujoco
import numpy as np

from socdiff_jax.check import mujoco_model
from socdiff_jax.robot import panda

#: Default interpolation resolution of `check_trajectory`: the largest joint step (rad)
#: between consecutive checked configurations. 0.05 rad (2.9 deg) is slightly finer than
#: the 3 deg M-pi-nets' expert used; at the Panda's reach (< 1.2 m from any axis) one
#: joint moving 0.05 rad displaces the robot surface by at most 6 cm, and a 50-waypoint
#: plan of typical length needs only a few extra checks per segment (MuJoCo: ~12 us each).
DEFAULT_RESOLUTION_RAD = 0.05

_kinematics, _collision = mujoco.mj_kinematics, mujoco.mj_collision


@dataclasses.dataclass(frozen=True)
class TrajectoryReport:
    """Result of checking one joint-space trajectory (waypoints and the segments between).

    Attributes:
      collision_free: no robot-obstacle penetration at any checked configuration.
      self_collision_free: no self-penetration (M-pi-nets pair filter).
      within_joint_limits: every waypoint within JOINT_LIMITS +- JOINT_LIMIT_TOLERANCE.
      first_collision_waypoint: index of the waypoint at or before the first colliding
        configuration (env or self), None if none.
      first_collision_position: fractional waypoint position of it (e.g. 12.4 = 40% of the
        way from waypoint 12 to 13), None if none.
      first_collision_pair: (geom name, geom name) of that contact, None if none.
      first_collision_kind: "env" or "self", None if none.
      num_checked: number of configurations checked (waypoints + interpolated).
      waypoints_collision_free, waypoints_self_collision_free: the same two verdicts read at the
        waypoints only (M-pi-nets' rule), from the same pass; None when `stop_at_first` ended the
        pass at a collision before the last waypoint, so that they are not known.
    """

    collision_free: bool
    self_collision_free: bool
    within_joint_limits: bool
    first_collision_waypoint: int | None
    first_collision_position: float | None
    first_collision_pair: tuple | None
    first_collision_kind: str | None
    num_checked: int
    waypoints_collision_free: bool | None = None
    waypoints_self_collision_free: bool | None = None

    @property
    def valid(self) -> bool:
        """Collision-free (env and self) and within joint limits."""
        return self.collision_free and self.self_collision_free and self.within_joint_limits


def within_limits(qs: np.ndarray, tol: float = panda.JOINT_LIMIT_TOLERANCE) -> np.ndarray:
    """(N, 7) -> (N,) bool: every joint within JOINT_LIMITS +- tol."""
    qs = np.asarray(qs, dtype=np.float64)
    lo, hi = panda.JOINT_LIMITS[:, 0] - tol, panda.JOINT_LIMITS[:, 1] + tol
    return np.all((qs >= lo) & (qs <= hi), axis=-1)


def limit_excess(qs: np.ndarray) -> np.ndarray:
    """(..., 7) -> (...,) radians by which the farthest joint lies outside JOINT_LIMITS (0 inside; nan
    where a joint is not finite)."""
    qs = np.asarray(qs, dtype=np.float64)
    lo, hi = panda.JOINT_LIMITS[:, 0], panda.JOINT_LIMITS[:, 1]
    return np.max(np.maximum(qs - hi, 0.0) + np.maximum(lo - qs, 0.0), axis=-1)


def interpolate(waypoints: np.ndarray, resolution_rad: float) -> tuple[np.ndarray, np.ndarray]:
    """Linear joint-space densification: (H, 7) -> configs (M, 7), positions (M,) in [0, H-1].

    Each segment gets ceil(max |dq| / resolution) sub-steps, so no joint moves more than
    `resolution_rad` between consecutive configurations; waypoints themselves are included.
    """
    waypoints = np.asarray(waypoints, dtype=np.float64)
    assert waypoints.ndim == 2 and waypoints.shape[1] == panda.DOF, waypoints.shape
    assert resolution_rad > 0
    configs, positions = [waypoints[:1]], [np.zeros(1)]
    for i in range(len(waypoints) - 1):
        q0, q1 = waypoints[i], waypoints[i + 1]
        n = max(1, int(np.ceil(np.max(np.abs(q1 - q0)) / resolution_rad)))
        s = np.arange(1, n + 1) / n
        configs.append(q0 + s[:, None] * (q1 - q0))
        positions.append(i + s)
    return np.concatenate(configs), np.concatenate(positions)


class MeshChecker:
    """MuJoCo CPU mesh collision checker for one scene (None: self-collision only).

    Not thread-safe (one MjData); make one checker per thread. `obstacles` (instead of a scene): the scene's
    `mujoco_model.obstacle_arrays`, plain numpy (a worker process's checker, `check.select.SelectPool`).
    """

    def __init__(self, scene=None, *, simplified: bool = False, obstacles: dict | None = None):
        self.model = mujoco_model.build_model(scene, simplified=simplified, obstacles=obstacles)
        self.data = mujoco.MjData(self.model)
        self.simplified = simplified
        self.geom_names = mujoco_model.geom_names(self.model)
        # Obstacles live in the world body (id 0); robot geoms in the link bodies.
        self._is_obstacle = [bool(b == 0) for b in self.model.geom_bodyid]
        self._qpos = self.data.qpos  # a view: writing it needs no attribute lookup per call
        tol = panda.JOINT_LIMIT_TOLERANCE
        self._lo = [float(x) - tol for x in panda.JOINT_LIMITS[:, 0]]
        self._hi = [float(x) + tol for x in panda.JOINT_LIMITS[:, 1]]

    def _collide(self, q: np.ndarray):
        """One configuration -> (env_pair or None, self_pair or None)."""
        m, d = self.model, self.data
        self._qpos[:] = q
        _kinematics(m, d)
        _collision(m, d)
        if d.ncon == 0:  # the common case: free, no contact arrays touched
            return None, None
        contact = d.contact
        dist = contact.dist
        geom = contact.geom
        env_pair = self_pair = None
        for k in np.flatnonzero(dist < 0.0).tolist():
            g1, g2 = int(geom[k, 0]), int(geom[k, 1])
            pair = (self.geom_names[g1], self.geom_names[g2])
            if self._is_obstacle[g1] or self._is_obstacle[g2]:
                env_pair = env_pair or pair
            else:
                self_pair = self_pair or pair
            if env_pair and self_pair:
                break
        return env_pair, self_pair

    def config_report(self, qs: np.ndarray) -> dict:
        """(N, 7) configurations -> dict of (N,) bool env_free, self_free, within_limits, plus
        env_pair / self_pair: lists of the first colliding (geom, geom) names or None."""
        qs = np.atleast_2d(np.asarray(qs, dtype=np.float64))
        assert qs.ndim == 2 and qs.shape[1] == panda.DOF, qs.shape
        n = len(qs)
        env_free, self_free = np.ones(n, bool), np.ones(n, bool)
        env_pairs, self_pairs = [None] * n, [None] * n
        collide = self._collide
        for i, q in enumerate(qs):
            e, s = collide(q)
            env_free[i], self_free[i] = e is None, s is None
            env_pairs[i], self_pairs[i] = e, s
        return {
            "env_free": env_free,
            "self_free": self_free,
            "within_limits": within_limits(qs),
            "env_pair": env_pairs,
            "self_pair": self_pairs,
        }

    def config_valid(self, q: np.ndarray) -> bool:
        """One configuration (7,) -> `configs_valid`'s answer for it, without building a report.

        The experts' planners ask this hundreds of thousands of times per shard (the sphere model's
        rejections go to the meshes): the joint limits first, then one narrow phase, and any
        penetrating contact (environment or self, the same pair filter) makes it invalid.
        """
        q = np.asarray(q, dtype=np.float64)
        if q.shape != (panda.DOF,):
            raise ValueError(f"config_valid: q must have shape ({panda.DOF},), got {q.shape}")
        for x, lo, hi in zip(q.tolist(), self._lo, self._hi):
            if not lo <= x <= hi:  # NaN fails too, as within_limits' comparisons do
                return False
        m, d = self.model, self.data
        self._qpos[:] = q
        _kinematics(m, d)
        _collision(m, d)
        return d.ncon == 0 or not bool(np.any(d.contact.dist < 0.0))

    def configs_valid(self, qs: np.ndarray) -> np.ndarray:
        """(N, 7) -> (N,) bool: env-free, self-free and within joint limits."""
        r = self.config_report(qs)
        return r["env_free"] & r["self_free"] & r["within_limits"]

    def env_clearance(self, q: np.ndarray, cap: float = 0.05) -> tuple[float, tuple | None]:
        """One configuration (7,) -> (distance in m from the moving robot to the nearest obstacle, capped at
        `cap`; negative when they penetrate, and the (robot geom, obstacle geom) names of that pair, None
        when nothing is within `cap`).

        MuJoCo's `mj_geomDistance` over every robot geom except the fixed base (`panda_link0` sits on the
        table, so its distance is the same for every configuration) and every obstacle. The collision test
        (`config_valid`) stays the check: the two agree on the sign except within about 0.1 mm, where
        the narrow phases differ (`mj_geomDistance` found -0.03 mm for a config the collision test passes).
        """
        q = np.asarray(q, dtype=np.float64)
        if q.shape != (panda.DOF,):
            raise ValueError(f"env_clearance: q must have shape ({panda.DOF},), got {q.shape}")
        if not cap > 0:
            raise ValueError(f"env_clearance: cap must be > 0, got {cap}")
        m, d = self.model, self.data
        self._qpos[:] = q
        _kinematics(m, d)
        best, pair, fromto = float(cap), None, np.zeros(6)
        for a, b in self._clearance_pairs:
            dist = float(mujoco.mj_geomDistance(m, d, a, b, cap, fromto))
            if dist < best:
                best, pair = dist, (self.geom_names[a], self.geom_names[b])
        return best, pair

    @functools.cached_property
    def _clearance_pairs(self) -> list[tuple[int, int]]:
        """(robot geom, obstacle geom) ids that `env_clearance` measures, the same for every configuration:
        every colliding robot geom except the fixed base's, against every obstacle."""
        m = self.model
        base = m.body("panda_link0").id
        obstacles = [g for g in range(m.ngeom) if self._is_obstacle[g]]
        robot = [g for g in range(m.ngeom) if not self._is_obstacle[g] and m.geom_bodyid[g] != base
                 and (m.geom_contype[g] or m.geom_conaffinity[g])]
        return [(a, b) for a in robot for b in obstacles]

    def trajectory_valid(self, waypoints: np.ndarray, *, resolution_rad: float = DEFAULT_RESOLUTION_RAD,
                         stride: int = 8) -> bool:
        """`check_trajectory(waypoints, resolution_rad=...).valid` without the report, sooner when it is False.

        The same configurations are tested with the same test, so the answer is the same; only their order
        differs: the joint limits at the waypoints first (the interpolated configurations lie between them),
        then every `stride`-th configuration of the densified path, then the rest, returning at the first
        penetrating contact. A colliding candidate usually collides over a run of neighbouring configurations,
        which the coarse pass meets after a few tests instead of somewhere along the whole path (the planner's
        final check reads only this verdict, over up to K candidates of a problem that has no valid one).
        """
        waypoints = np.asarray(waypoints, dtype=np.float64)
        if not np.all(within_limits(waypoints)):
            return False
        configs, _ = interpolate(waypoints, resolution_rad)
        stride = max(1, int(stride))
        order = np.concatenate([np.arange(0, len(configs), stride),
                                np.delete(np.arange(len(configs)), np.s_[::stride])]) if stride > 1 else None
        m, d, qpos = self.model, self.data, self._qpos
        for q in (configs if order is None else configs[order]):
            qpos[:] = q
            _kinematics(m, d)
            _collision(m, d)
            if d.ncon and np.any(d.contact.dist < 0.0):
                return False
        return True

    def check_trajectory(self, waypoints: np.ndarray, *, resolution_rad: float = DEFAULT_RESOLUTION_RAD,
                         stop_at_first: bool = False) -> TrajectoryReport:
        """Check waypoints (H, 7) and the linear segments between them at `resolution_rad`."""
        waypoints = np.asarray(waypoints, dtype=np.float64)
        configs, positions = interpolate(waypoints, resolution_rad)
        at_waypoint = positions == np.round(positions)  # i + n/n is exact; interior i + k/n never integral
        env_ok = self_ok = wp_env_ok = wp_self_ok = True
        first = None
        complete = True
        for j, (q, pos) in enumerate(zip(configs, positions)):
            e, s = self._collide(q)
            env_ok &= e is None
            self_ok &= s is None
            if at_waypoint[j]:
                wp_env_ok &= e is None
                wp_self_ok &= s is None
            if first is None and (e or s):
                first = (float(pos), e or s, "env" if e else "self")
                if stop_at_first:
                    complete = j == len(configs) - 1
                    break
        return TrajectoryReport(
            collision_free=bool(env_ok),
            self_collision_free=bool(self_ok),
            within_joint_limits=bool(np.all(within_limits(waypoints))),
            first_collision_waypoint=None if first is None else int(np.floor(first[0] + 1e-9)),
            first_collision_position=None if first is None else round(first[0], 6),
            first_collision_pair=None if first is None else first[1],
            first_collision_kind=None if first is None else first[2],
            num_checked=len(configs),
            waypoints_collision_free=bool(wp_env_ok) if complete else None,
            waypoints_self_collision_free=bool(wp_self_ok) if complete else None,
        )
