"""The planned hybrid expert (socdiff_jax.data.hybrid_planned): a gripper plan around a wall
that the straight-path expert cannot pass, checked by MuJoCo meshes; rejection statuses;
determinism; the gripper sphere set and the arm repulsion against independent references."""
from __future__ import annotations

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import mujoco
import numpy as np
import pytest

from socdiff_jax import check
from socdiff_jax.data import generate as gen
from socdiff_jax.data import hybrid_planned as hp
from socdiff_jax.data.hybrid_expert import _gripper_T, plan_hybrid
from socdiff_jax.robot import panda
from socdiff_jax.scene import io

DOWN = np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]])  # gripper z pointing down


def _reach(p: np.ndarray, R: np.ndarray) -> np.ndarray:
    """A configuration whose gripper is at (p, R): tracked from NEUTRAL without obstacles."""
    T0 = _gripper_T(panda.NEUTRAL[None])[0]
    targets = hp._interp_poses([(T0[:3, 3], T0[:3, :3]), (p, R)], 0.01, 0.05)
    return hp.track_gripper_path(panda.NEUTRAL, targets, None)[-1]


def _problem(cuboids: list, p_start, p_goal) -> gen._ScenePy:
    """A problem with generate.py's checkers (sphere model + mesh fallback, mesh `accept`)."""
    qs, qg = _reach(np.asarray(p_start), DOWN), _reach(np.asarray(p_goal), DOWN)
    gp, gq = io.right_gripper_pose(qg)
    gq = np.asarray(gq, dtype=np.float64)
    c = np.array([b[0] for b in cuboids], float).reshape(-1, 3)
    d = np.array([b[1] for b in cuboids], float).reshape(-1, 3)
    spec = io.ProblemSpec("tabletop", "task_oriented", qs, gp, gq, qg, io.default_target_volume(gp, gq),
                          cuboid_centers=c, cuboid_dims=d, cuboid_quats=np.tile([1.0, 0, 0, 0], (len(c), 1)))
    prob = gen._ScenePy(spec, 0.05)
    assert prob.is_valid(qs) and prob.is_valid(qg)
    return prob


#: A 40 cm high wall between the start (y = -0.3) and the goal (y = +0.3) gripper positions.
WALL = [((0.5, 0.0, 0.2), (0.5, 0.04, 0.4))]


@pytest.fixture(scope="module")
def wall_problem():
    return _problem(WALL, (0.5, -0.3, 0.25), (0.5, 0.3, 0.25))


def _planned(prob, **kw):
    return hp.plan_hybrid_planned(prob.start, prob.goal_position, prob.goal_quat, prob.is_valid,
                                  motion_valid=prob.motion_valid, accept=prob.accept,
                                  obstacles=prob.obstacles, **kw)


_MJ = []


def _mujoco_right_gripper(q: np.ndarray) -> np.ndarray:
    """right_gripper position (3,) by MuJoCo: panda_hand origin + 0.1 m along its z (link8 = hand origin)."""
    if not _MJ:
        _MJ.append(check.MeshChecker(None))
    mc = _MJ[0]
    mc.data.qpos[:] = q
    mujoco.mj_kinematics(mc.model, mc.data)
    b = mujoco.mj_name2id(mc.model, mujoco.mjtObj.mjOBJ_BODY, "panda_hand")
    return mc.data.xpos[b] + 0.1 * mc.data.xmat[b].reshape(3, 3)[:, 2]


def test_wall_straight_expert_fails_planned_solves(wall_problem):
    prob = wall_problem
    simple = plan_hybrid(prob.start, prob.goal_position, prob.goal_quat, prob.is_valid,
                         motion_valid=prob.motion_valid, accept=prob.accept)
    assert simple.waypoints is None and simple.status == "collision"
    res = _planned(prob, seed=3)
    assert res.status == "ok", res
    assert res.times["gripper_planned"] == 1.0  # the straight gripper path is blocked
    assert "simple_fallback" not in res.times
    wp = res.waypoints
    assert wp.shape == (50, 7) and np.array_equal(wp[0], prob.start)
    # Independent: MuJoCo meshes at every waypoint and every 0.01 rad between them.
    rep = check.MeshChecker(gen._NumpyScene(prob.obstacles)).check_trajectory(wp, resolution_rad=0.01)
    assert rep.valid, rep
    assert rep.num_checked > 100
    # Where the gripper crosses the wall's plane (y = 0) it is above the wall or beyond its ends.
    P = np.stack([_mujoco_right_gripper(q) for q in check.interpolate(wp, 0.01)[0]])
    k = int(np.argmax(P[:, 1] > 0.0))
    assert P[0, 1] < -0.2 and P[-1, 1] > 0.2 and k > 0
    assert P[k, 2] > 0.4 or not 0.25 < P[k, 0] < 0.75, P[k]
    # M-pi-nets' rules on the output, recomputed here.
    assert np.max(np.abs(np.diff(wp, n=3, axis=0))) <= 0.15
    assert np.all(check.within_limits(wp))
    # Hindsight goal = right_gripper of the last waypoint (MuJoCo FK), within 5 cm of the target.
    p_mj = _mujoco_right_gripper(wp[-1])
    np.testing.assert_allclose(res.revised_goal_position, p_mj, atol=1e-6)
    assert np.linalg.norm(p_mj - prob.goal_position) < 0.05
    assert res.final_miss == pytest.approx(np.linalg.norm(p_mj - prob.goal_position), abs=1e-6)
    R = hp._quat_to_R(res.revised_goal_quat)
    np.testing.assert_allclose(R, _gripper_T(wp[-1:])[0][:3, :3], atol=1e-5)


def test_deterministic_for_a_seed(wall_problem):
    # AORRTC stops at the validity-check budget; a long time limit keeps a loaded machine from
    # cutting it short (with the default 1 s that would change the plan).
    cfg = hp.HybridPlannedConfig(time_limit=30.0)
    a, b = _planned(wall_problem, seed=11, cfg=cfg), _planned(wall_problem, seed=11, cfg=cfg)
    assert a.status == b.status
    assert a.times["gripper_planned"] == 1.0
    if a.waypoints is not None:
        np.testing.assert_array_equal(a.waypoints, b.waypoints)
    assert a.final_miss == b.final_miss


def test_free_straight_path_skips_the_planner():
    # An obstacle off to the side: the straight gripper path is free.
    prob = _problem([((0.5, 0.6, 0.1), (0.2, 0.1, 0.2))], (0.45, -0.2, 0.3), (0.45, 0.2, 0.3))
    res = _planned(prob, seed=0)
    assert res.status == "ok"
    assert res.times["gripper_planned"] == 0.0
    assert check.MeshChecker(gen._NumpyScene(prob.obstacles)).check_trajectory(res.waypoints, resolution_rad=0.01).valid


def test_rejections(wall_problem):
    prob = wall_problem
    far = np.array([1.6, 0.0, 0.5])  # beyond the Panda's reach (io.reach_bound: ~1.19 m from link1)
    origin, radius = io.reach_bound()
    assert np.linalg.norm(far - origin) > radius
    # With obstacles the gripper planner refuses an unreachable target ...
    res = hp.plan_hybrid_planned(prob.start, far, prob.goal_quat, prob.is_valid, motion_valid=prob.motion_valid,
                                 accept=prob.accept, obstacles=prob.obstacles, seed=0)
    assert res.status == "no_path" and res.waypoints is None
    # ... without them the follower runs and misses by more than 5 cm.
    res = hp.plan_hybrid_planned(prob.start, far, prob.goal_quat, prob.is_valid, motion_valid=prob.motion_valid)
    assert res.status == "miss" and res.waypoints is None and res.final_miss > 0.05
    # A start in collision.
    mesh = check.MeshChecker(gen._NumpyScene(prob.obstacles))
    bad_q = _reach(np.array([0.5, 0.0, 0.3]), DOWN)  # the hand inside the wall
    assert not mesh.configs_valid(bad_q[None])[0]
    res = hp.plan_hybrid_planned(bad_q, prob.goal_position, prob.goal_quat, prob.is_valid, obstacles=prob.obstacles)
    assert res.status == "invalid_start" and res.waypoints is None
    # `accept` has the last word.
    res = hp.plan_hybrid_planned(prob.start, prob.goal_position, prob.goal_quat, prob.is_valid,
                                 motion_valid=prob.motion_valid, accept=lambda wp: False,
                                 obstacles=prob.obstacles, seed=3)
    assert res.status == "rejected" and res.waypoints is None
    assert set(hp.STATUSES) >= {"ok", "invalid_start", "collision", "miss", "jerk", "limits", "rejected", "no_path"}


def test_gripper_spheres_follow_their_frames():
    # Placed at the right_gripper pose of random configurations, the gripper set coincides with the
    # sphere model's hand / finger spheres placed by their own frames' FK.
    from socdiff_jax.robot import spheres as sm

    center, radius, frames = sm._fitted()
    idx = [i for i, f in enumerate(frames) if panda.FRAME_NAMES[f] in hp.GRIPPER_LINKS]
    local, rad = hp.gripper_spheres()
    np.testing.assert_array_equal(rad, radius[idx])
    qs = np.random.default_rng(0).uniform(panda.JOINT_LIMITS[:, 0], panda.JOINT_LIMITS[:, 1], (20, 7))
    F = io.forward_kinematics_np(qs)
    for T in F:
        ref = np.stack([T[frames[i], :3, :3] @ center[i] + T[frames[i], :3, 3] for i in idx])
        Trg = T[panda.FRAME_INDEX["right_gripper"]]
        np.testing.assert_allclose(local @ Trg[:3, :3].T + Trg[:3, 3], ref, atol=1e-9)


def test_gripper_checker_is_conservative_against_mujoco():
    # Random configurations near boxes: every MuJoCo contact of the hand or a finger with an obstacle
    # is flagged by GripperChecker (margin 0) at that configuration's right_gripper pose.
    rng = np.random.default_rng(1)
    ob = io.filtered_obstacles(io.ProblemSpec(
        "tabletop", "task_oriented", panda.NEUTRAL, np.zeros(3), np.array([1.0, 0, 0, 0]), None,
        io.default_target_volume(np.zeros(3)),
        cuboid_centers=np.array([[0.5, 0.0, 0.3], [0.0, 0.5, 0.5]]), cuboid_dims=np.array([[0.1, 0.6, 0.05], [0.4, 0.05, 0.4]]),
        cuboid_quats=np.array([[0.96, 0.0, 0.28, 0.0], [1.0, 0, 0, 0]]),
        cylinder_centers=np.array([[0.4, -0.4, 0.4]]), cylinder_radii=np.array([0.08]),
        cylinder_heights=np.array([0.5]), cylinder_quats=np.array([[1.0, 0, 0, 0]])))
    mesh = check.MeshChecker(gen._NumpyScene(ob))
    gc = hp.GripperChecker(ob, 0.0)
    qs = rng.uniform(panda.JOINT_LIMITS[:, 0], panda.JOINT_LIMITS[:, 1], (1500, 7))
    rep = mesh.config_report(qs)
    T = _gripper_T(qs)
    hits = 0
    for k, pair in enumerate(rep["env_pair"]):
        if pair is not None and any(n in hp.GRIPPER_LINKS for n in pair):
            hits += 1
            assert not gc(T[k]), (k, pair)
    assert hits >= 10  # the test saw contacts


def _penalty_reference(q, ob, margin):
    """Numpy brute force: sum of max(0, margin - (signed distance - r))^2 over arm spheres x cuboids."""
    from socdiff_jax.robot import spheres as sm

    center, radius, frames = sm._fitted()
    T = io.forward_kinematics_np(q[None])[0]
    total = 0.0
    for c, r, f in zip(center, radius, frames):
        if panda.FRAME_NAMES[f] == "panda_link0":
            continue
        x = T[f, :3, :3] @ c + T[f, :3, 3]
        for bc, bd, bq in zip(ob["cuboid_centers"], ob["cuboid_dims"], ob["cuboid_quats"]):
            R = hp._quat_to_R(bq)
            loc = R.T @ (x - bc)
            e = np.abs(loc) - bd / 2
            sd = np.linalg.norm(np.maximum(e, 0)) if np.any(e > 0) else np.max(e)
            total += max(0.0, margin - (sd - r)) ** 2
    return total


def test_arm_repulsion_matches_numpy_reference():
    ob = {"cuboid_centers": np.array([[0.45, 0.05, 0.35]]), "cuboid_dims": np.array([[0.2, 0.3, 0.05]]),
          "cuboid_quats": np.array([[0.98, 0.1, 0.0, 0.17]]), **{k: np.zeros(s) for k, s in (
              ("cylinder_centers", (0, 3)), ("cylinder_radii", (0,)), ("cylinder_heights", (0,)),
              ("cylinder_quats", (0, 4)))}}
    ob["cuboid_quats"] /= np.linalg.norm(ob["cuboid_quats"], axis=1, keepdims=True)
    rep = hp.ArmRepulsion(ob, 0.05)
    rng = np.random.default_rng(2)
    seen = 0
    for _ in range(40):
        q = panda.NEUTRAL + rng.normal(0, 0.3, 7)
        ref = _penalty_reference(q, ob, 0.05)
        p, g = rep(q)
        assert p == pytest.approx(ref, rel=1e-9, abs=1e-12)
        if ref > 1e-4:
            seen += 1
            h = 1e-5
            gref = np.array([(_penalty_reference(q + h * e, ob, 0.05) - _penalty_reference(q - h * e, ob, 0.05)) / (2 * h)
                             for e in np.eye(7)])
            np.testing.assert_allclose(g, gref, rtol=2e-2, atol=1e-4 * np.max(np.abs(gref)))
    assert seen >= 3


def test_fast_state_check_matches_pose_rules():
    # OMPL's numba state check = the pose-level rules (bounds, reach, base radius, gripper spheres).
    ob = {"cuboid_centers": np.array([[0.5, 0.0, 0.3]]), "cuboid_dims": np.array([[0.3, 0.3, 0.3]]),
          "cuboid_quats": np.array([[1.0, 0, 0, 0]]), "cylinder_centers": np.array([[0.0, 0.5, 0.3]]),
          "cylinder_radii": np.array([0.1]), "cylinder_heights": np.array([0.4]),
          "cylinder_quats": np.array([[1.0, 0, 0, 0]])}
    gc = hp.GripperChecker(ob, 0.01)
    lo, hi, sh = np.array([-1.2, -1.2, -0.2]), np.array([1.2, 1.2, 1.4]), hp._shoulder()
    params = np.concatenate([lo, hi, sh, [0.79, 0.25]])
    rng = np.random.default_rng(4)
    verdicts = []
    for _ in range(3000):
        p = rng.uniform([-1.3, -1.3, -0.3], [1.3, 1.3, 1.5])
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        T = hp._pose(p, hp._quat_to_R(q))
        w = p - 0.207 * T[:3, 2]
        ref = (np.all(p >= lo) and np.all(p <= hi) and np.linalg.norm(w - sh) <= 0.79
               and min(np.hypot(*p[:2]), np.hypot(*w[:2])) >= 0.25 and gc(T))
        got = gc.state_ok(*p, *q, params)
        assert got == ref
        verdicts.append(got)
    assert 50 < sum(verdicts) < 2950
