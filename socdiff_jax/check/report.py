"""`check_problem`: the JSON report of one trajectory against one planning problem.

Success criteria (docs: /work/shared/reference/mpinets_benchmark.md):
- success_paper: no environment collision and no self-collision at any checked
  configuration (waypoints and the linear segments between them), as the seed paper.
- success_mpinets: success_paper and within joint limits (+- 1e-5), final right_gripper
  within 1 cm and 15 deg of the goal, inside the target volume, outside every negative volume.
"""
from __future__ import annotations

import numpy as np

from socdiff_jax import transforms
from socdiff_jax.check.mesh import DEFAULT_RESOLUTION_RAD, MeshChecker
from socdiff_jax.robot import panda

POSITION_TOLERANCE_M = 0.01
ORIENTATION_TOLERANCE_DEG = 15.0


def right_gripper_pose(q: np.ndarray) -> np.ndarray:
    """(7,) -> (4, 4) world pose of the right_gripper frame, by the host's float64 numpy forward kinematics
    (`metrics.right_gripper_poses`, the FK of the records' metrics).

    Not JAX: a JAX call here would be queued on the default device behind whatever the caller had dispatched,
    and `evaluate` scores a chunk's records while the next chunk's chain runs, so each chunk's records waited for
    that whole chain (session 32, NOTES row 28). The two FKs agree to about 1e-6 m (test).
    """
    from socdiff_jax import metrics

    q = np.asarray(q, dtype=np.float64)
    if q.shape != (panda.DOF,):
        raise ValueError(f"right_gripper_pose: q must have shape ({panda.DOF},), got {q.shape}")
    return metrics.right_gripper_poses(q[None])[0]


def point_in_box(p: np.ndarray, center, dims, quat_wxyz, tol: float = 0.0) -> bool:
    """Is point p (3,) inside the oriented box (full sides dims), grown by tol?"""
    R = transforms.quat_to_rotmat(np.asarray(quat_wxyz, dtype=np.float64))
    local = R.T @ (np.asarray(p, float) - np.asarray(center, float))
    return bool(np.all(np.abs(local) <= np.asarray(dims, float) / 2 + tol))


def _boxes(volumes) -> list:
    """Volume pytree (masked, any leading shape) / Box / (center, dims, quat) / list -> [(c, d, q)]."""
    if volumes is None:
        return []
    if hasattr(volumes, "mask"):  # a scene.types.Volume
        c = np.asarray(volumes.center, float).reshape(-1, 3)
        d = np.asarray(volumes.dims, float).reshape(-1, 3)
        q = np.asarray(volumes.quat, float).reshape(-1, 4)
        m = np.asarray(volumes.mask, bool).reshape(-1)
        return [(c[i], d[i], q[i]) for i in np.flatnonzero(m)]
    if hasattr(volumes, "quat_wxyz"):  # a scene.io.Box
        return [(volumes.center, volumes.dims, volumes.quat_wxyz)]
    if isinstance(volumes, tuple) and len(volumes) == 3 and np.shape(volumes[0]) == (3,):
        return [volumes]
    out = []
    for v in volumes:
        out.extend(_boxes(v))
    return out


class _Obstacles:
    """Duck-typed Scene (unpadded, every entry masked in) built from a ProblemSpec's arrays."""

    def __init__(self, spec):
        self.cuboid_center = np.asarray(spec.cuboid_centers, float).reshape(-1, 3)
        self.cuboid_dims = np.asarray(spec.cuboid_dims, float).reshape(-1, 3)
        self.cuboid_quat = np.asarray(spec.cuboid_quats, float).reshape(-1, 4)
        self.cuboid_mask = np.ones(len(self.cuboid_center), bool)
        self.cylinder_center = np.asarray(spec.cylinder_centers, float).reshape(-1, 3)
        self.cylinder_radius = np.asarray(spec.cylinder_radii, float).reshape(-1)
        self.cylinder_height = np.asarray(spec.cylinder_heights, float).reshape(-1)
        self.cylinder_quat = np.asarray(spec.cylinder_quats, float).reshape(-1, 4)
        self.cylinder_mask = np.ones(len(self.cylinder_center), bool)


def problem_fields(problem) -> dict:
    """A `scene.types.Problem` pytree or a `scene.io.ProblemSpec` -> check_problem_arrays kwargs."""
    if hasattr(problem, "goal_quat_wxyz"):  # ProblemSpec (plain numpy)
        return dict(start=problem.start, goal_position=problem.goal_position, goal_quat=problem.goal_quat_wxyz,
                    target_volume=problem.target_volume, negative_volumes=list(problem.negative_volumes),
                    scene=_Obstacles(problem))
    return dict(start=problem.start, goal_position=problem.goal_position, goal_quat=problem.goal_quat,
                target_volume=problem.target_volume, negative_volumes=problem.negative_volumes,
                scene=problem.scene)


def check_problem(problem, waypoints, *, resolution_rad: float = DEFAULT_RESOLUTION_RAD,
                  checker: MeshChecker | None = None) -> dict:
    """Check a trajectory (H, 7) against a Problem pytree or ProblemSpec -> JSON-able report."""
    return check_problem_arrays(waypoints, resolution_rad=resolution_rad, checker=checker, **problem_fields(problem))


def check_problem_arrays(waypoints, *, goal_position, goal_quat, scene=None, start=None, target_volume=None,
                         negative_volumes=None, resolution_rad: float = DEFAULT_RESOLUTION_RAD,
                         checker: MeshChecker | None = None) -> dict:
    """Check a trajectory (H, 7) against plain problem fields -> JSON-able report.

    Args:
      waypoints: (H, 7) joint trajectory (rad).
      goal_position: (3,) right_gripper target (m); goal_quat: (4,) w, x, y, z.
      scene: Scene pytree (or duck-typed) of obstacles, None for none.
      start: optional (7,) start configuration; reported as start_deviation_rad.
      target_volume: Volume / Box / (center (3,), dims (3,), quat (4,)); None: not required.
      negative_volumes: masked Volume, or a list of boxes as above.
      resolution_rad: max joint step between checked configurations.
      checker: reuse a MeshChecker built for this scene (else one is built).
    Returns:
      dict with collision_free, first_collision ({waypoint, position, pair, kind} or None),
      self_collision_free, within_joint_limits, position_error_m, orientation_error_deg,
      in_target_volume, outside_negative_volumes, success_paper, success_mpinets, and more.
      The `*_at_waypoints` verdicts and `success_paper_waypoints` / `success_mpinets_waypoints` read the
      same criteria with collisions checked at the waypoints only (M-pi-nets' rule, "no collision at any
      waypoint"), not also between them; they can only be as true or truer than the others.
    """
    waypoints = np.asarray(waypoints, dtype=np.float64)
    assert waypoints.ndim == 2 and waypoints.shape[1] == panda.DOF, waypoints.shape
    checker = checker if checker is not None else MeshChecker(scene)
    traj = checker.check_trajectory(waypoints, resolution_rad=resolution_rad)
    T = right_gripper_pose(waypoints[-1])
    p, R = T[:3, 3], T[:3, :3]
    R_goal = transforms.quat_to_rotmat(np.asarray(goal_quat, dtype=np.float64))
    pos_err = float(np.linalg.norm(p - np.asarray(goal_position, float)))
    ori_err = float(np.degrees(transforms.rotation_angle_between(R, R_goal)))
    targets = _boxes(target_volume)
    in_target = all(point_in_box(p, *b) for b in targets)
    outside_neg = not any(point_in_box(p, *b) for b in _boxes(negative_volumes))
    success_paper = traj.collision_free and traj.self_collision_free
    goal_ok = (traj.within_joint_limits and pos_err < POSITION_TOLERANCE_M and ori_err < ORIENTATION_TOLERANCE_DEG
               and in_target and outside_neg)
    success_mpinets = success_paper and goal_ok
    wp_env, wp_self = traj.waypoints_collision_free, traj.waypoints_self_collision_free  # the same pass
    first = None
    if traj.first_collision_position is not None:
        first = {"waypoint": traj.first_collision_waypoint, "position": traj.first_collision_position,
                 "pair": list(traj.first_collision_pair), "kind": traj.first_collision_kind}
    report = {
        "collision_free": traj.collision_free,
        "first_collision": first,
        "self_collision_free": traj.self_collision_free,
        "within_joint_limits": traj.within_joint_limits,
        "position_error_m": pos_err,
        "orientation_error_deg": ori_err,
        "in_target_volume": bool(in_target),
        "outside_negative_volumes": bool(outside_neg),
        "success_paper": bool(success_paper),
        "success_mpinets": bool(success_mpinets),
        "collision_free_at_waypoints": wp_env,
        "self_collision_free_at_waypoints": wp_self,
        "success_paper_waypoints": wp_env and wp_self,
        "success_mpinets_waypoints": bool(wp_env and wp_self and goal_ok),
        "num_waypoints": int(len(waypoints)),
        "num_checked_configurations": traj.num_checked,
        "resolution_rad": float(resolution_rad),
        "simplified_meshes": checker.simplified,
    }
    if start is not None:
        report["start_deviation_rad"] = float(np.max(np.abs(waypoints[0] - np.asarray(start, float))))
    return report
