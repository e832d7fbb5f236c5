"""Global expert, shortcutting and time parameterisation on toy joint-space problems and one
hand-made box scene; references: analytic segment-ball distances, scipy spline derivatives
sampled densely, finite differences, and the MuJoCo mesh checker."""
import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import numpy as np
from scipy.interpolate import CubicSpline

from socdiff_jax.data import smoothing
from socdiff_jax.data.global_expert import GlobalExpertConfig, plan_global
from socdiff_jax.robot import panda

START = panda.NEUTRAL.copy()
GOAL = np.array([1.2, 0.4, 0.3, -1.2, 0.5, 2.4, 1.0])
BALL_C = 0.5 * (START + GOAL)  # blocks the straight line: the expert must detour
BALL_R = 0.8


def _ball_free(q):
    return bool(np.linalg.norm(q - BALL_C) > BALL_R)


def _segment_ball_distance(a, b, c):
    """Exact distance from ball centre c to the segment a-b (independent of any sampling)."""
    d = b - a
    t = np.clip(np.dot(c - a, d) / max(np.dot(d, d), 1e-300), 0.0, 1.0)
    return np.linalg.norm(a + t * d - c)


def test_straight_line_is_blocked():
    assert _segment_ball_distance(START, GOAL, BALL_C) < BALL_R


def test_global_expert_toy_problem():
    cfg = GlobalExpertConfig(time_limit=2.0)
    res = plan_global(START, GOAL, _ball_free, rng=np.random.default_rng(0), seed=1, cfg=cfg)
    assert res.status == "ok", res.status
    wp = res.waypoints
    assert wp.shape == (50, 7)
    np.testing.assert_array_equal(wp[0], START)
    np.testing.assert_array_equal(wp[-1], GOAL)
    # Every segment between consecutive waypoints stays outside the ball (exact distance).
    dists = [_segment_ball_distance(wp[i], wp[i + 1], BALL_C) for i in range(49)]
    assert min(dists) > BALL_R
    assert np.all(wp >= panda.JOINT_LIMITS[:, 0]) and np.all(wp <= panda.JOINT_LIMITS[:, 1])
    # Limits by finite differences at the sampled times.
    dt = res.duration / 49
    vel = np.abs(np.diff(wp, axis=0)) / dt
    acc = np.abs(np.diff(wp, n=2, axis=0)) / dt**2
    assert np.all(vel <= panda.VELOCITY_LIMITS * (1 + 1e-9))
    assert np.all(acc <= panda.ACCELERATION_LIMITS * (1 + 1e-9))
    # Not needlessly slow: some joint uses at least 10% of a limit at the samples (the spline's
    # peaks, where a limit is met, can fall between the 50 samples).
    assert max(np.max(vel / panda.VELOCITY_LIMITS), np.max(acc / panda.ACCELERATION_LIMITS)) > 0.1


def test_global_expert_reproducible():
    cfg = GlobalExpertConfig(time_limit=2.0)
    a = plan_global(START, GOAL, _ball_free, rng=np.random.default_rng(3), seed=11, cfg=cfg)
    b = plan_global(START, GOAL, _ball_free, rng=np.random.default_rng(3), seed=11, cfg=cfg)
    np.testing.assert_array_equal(a.waypoints, b.waypoints)


def test_multiple_goals_and_failure_reasons():
    far = GOAL.copy()
    far[0] = -2.0
    res = plan_global(START, np.stack([BALL_C, far]), _ball_free, seed=2, cfg=GlobalExpertConfig(time_limit=2.0))
    assert res.status == "ok" and res.goal_index == 1
    np.testing.assert_array_equal(res.waypoints[-1], far)
    assert plan_global(BALL_C, GOAL, _ball_free).status == "invalid_start"
    assert plan_global(START, BALL_C, _ball_free).status == "invalid_goal"
    # A shell around the goal makes it unreachable.
    shell = lambda q: not (0.3 < np.linalg.norm(q - GOAL) < 0.6)  # noqa: E731
    assert plan_global(START, GOAL, shell, cfg=GlobalExpertConfig(time_limit=0.3)).status == "no_plan"
    assert plan_global(START, GOAL, _ball_free, accept=lambda wp: False, seed=1).status == "rejected"


def test_spline_derivative_bounds_match_dense_sampling():
    rng = np.random.default_rng(0)
    path = np.cumsum(rng.normal(size=(6, 7)), axis=0)
    u = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
    spline = CubicSpline(u / u[-1], path, axis=0, bc_type="clamped")
    vmax, amax = smoothing._max_abs_derivatives(spline)
    x = np.linspace(0, 1, 200001)
    v_ref = np.max(np.abs(spline.derivative(1)(x)), axis=0)
    a_ref = np.max(np.abs(spline.derivative(2)(x)), axis=0)
    # Exact maxima: never below a dense sample, and above it only by the sampling gap.
    assert np.all(vmax >= v_ref * (1 - 1e-12)) and np.all(amax >= a_ref * (1 - 1e-12))
    np.testing.assert_allclose(vmax, v_ref, rtol=1e-4)
    np.testing.assert_allclose(amax, a_ref, rtol=1e-4)


def test_time_parameterize_limits_and_ends():
    rng = np.random.default_rng(1)
    path = np.clip(panda.NEUTRAL + np.cumsum(rng.normal(scale=0.4, size=(5, 7)), axis=0),
                   panda.JOINT_LIMITS[:, 0], panda.JOINT_LIMITS[:, 1])
    wp, duration = smoothing.time_parameterize(path, panda.VELOCITY_LIMITS, panda.ACCELERATION_LIMITS)
    assert wp.shape == (50, 7)
    np.testing.assert_array_equal(wp[0], path[0])
    np.testing.assert_array_equal(wp[-1], path[-1])
    v, a = smoothing.finite_difference_limits(wp, duration)
    assert np.all(v <= panda.VELOCITY_LIMITS) and np.all(a <= panda.ACCELERATION_LIMITS)
    # The spline passes through every vertex of the path.
    dists = np.min(np.linalg.norm(wp[:, None] - path[None], axis=-1), axis=0)
    assert dists[0] == 0 and dists[-1] == 0


def test_shortcut_straightens_free_path_and_respects_obstacles():
    rng = np.random.default_rng(0)
    zig = np.stack([START + (GOAL - START) * s + (0.3 * (-1) ** k) * np.eye(7)[1]
                    for k, s in enumerate(np.linspace(0, 1, 9))])
    zig[0], zig[-1] = START, GOAL
    free = smoothing.motion_valid_from(lambda q: True)
    out = smoothing.shortcut(zig, free, rng, iters=200)
    length = np.sum(np.linalg.norm(np.diff(out, axis=0), axis=1))
    assert length < 1.05 * np.linalg.norm(GOAL - START)
    np.testing.assert_array_equal(out[0], START)
    np.testing.assert_array_equal(out[-1], GOAL)
    # With the ball, a detour path stays outside it after shortcutting.
    h = (GOAL - START) / np.linalg.norm(GOAL - START)
    p = np.eye(7)[2] - np.dot(np.eye(7)[2], h) * h
    p *= 1.2 * BALL_R / np.linalg.norm(p)
    detour = smoothing.densify(np.stack([START, START + p, GOAL + p, GOAL]), 0.2)
    assert min(_segment_ball_distance(detour[i], detour[i + 1], BALL_C) for i in range(len(detour) - 1)) > BALL_R
    mv = smoothing.motion_valid_from(_ball_free)
    out = smoothing.shortcut(detour, mv, rng, iters=200, max_step=0.01)
    assert min(_segment_ball_distance(out[i], out[i + 1], BALL_C) for i in range(len(out) - 1)) > BALL_R * 0.999


def _box_scene():
    from socdiff_jax.data.generate import _NumpyScene

    ob = {"cuboid_centers": np.array([[0.32, 0.0, 0.5]]), "cuboid_dims": np.array([[0.1, 0.1, 0.1]]),
          "cuboid_quats": np.array([[1.0, 0, 0, 0]]), "cylinder_centers": np.zeros((0, 3)),
          "cylinder_radii": np.zeros(0), "cylinder_heights": np.zeros(0), "cylinder_quats": np.zeros((0, 4))}
    return _NumpyScene(ob)


def test_box_scene_trajectory_passes_mesh_check():
    from socdiff_jax.check import MeshChecker
    from socdiff_jax.check.spheres_check import SphereChecker

    scene = _box_scene()
    mesh, sphere = MeshChecker(scene), SphereChecker(scene)
    start, goal = panda.NEUTRAL.copy(), panda.NEUTRAL.copy()
    start[0], goal[0] = -1.0, 1.0
    line = start + np.linspace(0, 1, 21)[:, None] * (goal - start)
    assert mesh.configs_valid(np.stack([start, goal])).all() and not mesh.configs_valid(line).all()
    accept = lambda wp: mesh.check_trajectory(wp, resolution_rad=0.05).valid  # noqa: E731
    res = plan_global(start, goal, sphere.config_valid, motion_valid=sphere.motion_valid, accept=accept,
                      seed=5, cfg=GlobalExpertConfig(time_limit=5.0))
    assert res.status == "ok", res.status
    # Independent, finer re-check with the meshes.
    rep = mesh.check_trajectory(res.waypoints, resolution_rad=0.01)
    assert rep.valid, rep


def test_stop_and_go_follows_polyline_within_limits():
    path = np.stack([START, START + 0.5 * np.eye(7)[0], START + 0.5 * np.eye(7)[0] + 0.3 * np.eye(7)[3]])
    wp, duration = smoothing.stop_and_go(path, panda.VELOCITY_LIMITS, panda.ACCELERATION_LIMITS)
    assert wp.shape == (50, 7)
    np.testing.assert_array_equal(wp[[0, -1]], path[[0, -1]])
    v, a = smoothing.finite_difference_limits(wp, duration)
    assert np.all(v <= panda.VELOCITY_LIMITS) and np.all(a <= panda.ACCELERATION_LIMITS * (1 + 1e-9))
    # Every waypoint lies on one of the two axis-aligned segments: joint 0 moves first, then joint 3.
    first = np.all(np.delete(wp - START, 0, axis=1) == 0, axis=1)
    second = np.all(np.delete(wp - path[1], 3, axis=1) == 0, axis=1)
    assert np.all(first | second)
    assert np.all(np.diff(wp[:, 0]) >= 0) and np.all(np.diff(wp[:, 3]) >= 0)


def test_hybrid_expert_reaches_pose_and_revises_goal():
    import jax.numpy as jnp

    from socdiff_jax.data.hybrid_expert import HybridExpertConfig, plan_hybrid
    from socdiff_jax.robot.kinematics import forward_kinematics, load_robot
    from socdiff_jax.scene.io import right_gripper_pose

    q_target = panda.NEUTRAL + np.array([0.5, 0.0, 0.0, 0.4, 0.0, -0.3, 0.0])
    pg, quat = right_gripper_pose(q_target)
    res = plan_hybrid(panda.NEUTRAL, pg, quat, lambda q: True)
    assert res.status == "ok", res.status
    assert res.waypoints.shape == (50, 7)
    np.testing.assert_array_equal(res.waypoints[0], panda.NEUTRAL)
    # Hindsight goal = FK of the last waypoint, checked with the JAX kinematics (a second FK).
    T = np.asarray(forward_kinematics(load_robot(), jnp.asarray(res.waypoints[-1])))
    T_rg = T[panda.FRAME_INDEX["right_gripper"]]
    np.testing.assert_allclose(T_rg[:3, 3], res.revised_goal_position, atol=1e-4)
    assert np.linalg.norm(T_rg[:3, 3] - pg) < 0.005
    assert np.max(np.abs(np.diff(res.waypoints, n=3, axis=0))) <= 0.15
    # Rejection rules.
    assert plan_hybrid(panda.NEUTRAL, pg + np.array([2.0, 0, 0]), quat, lambda q: True).status == "miss"
    assert plan_hybrid(panda.NEUTRAL, pg, quat, lambda q: True, cfg=HybridExpertConfig(jerk_limit=1e-9)).status == "jerk"
    mid = 0.5 * (panda.NEUTRAL + q_target)
    blocked = lambda q: np.linalg.norm(q - mid) > 0.2  # noqa: E731
    assert plan_hybrid(panda.NEUTRAL, pg, quat, blocked).status == "collision"
