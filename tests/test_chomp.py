"""CHOMP baseline: smoothness algebra, the optimiser on a toy scene, the planner wrapper.

References: numpy's matrix inverse and jax.grad for the smoothness term, `costs.sum_of_costs`
(the cost module, not the optimiser) for J, a fresh MuJoCo MeshChecker for the final check,
the analytic straight line for the obstacle-free optimum. Tiny sizes (H = 10, 40 iterations,
3 restarts) and one compiled optimiser shared by every test through a module fixture.
"""
import json
import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from socdiff_jax import chomp, costs, evaluate
from socdiff_jax.check import MeshChecker, within_limits
from socdiff_jax.robot import panda
from socdiff_jax.scene import io

H = 10
# 2 lambda / eta = 0.5: the obstacle-free iteration halves the distance to the line each step
CFG = chomp.ChompConfig(horizon=H, iterations=40, lambda_smooth=0.5, eta=2.0, max_step_rad=0.1, cost_step=1,
                        restarts=3, noise_std_rad=0.3)


def _spec(box=True, start=None, goal=None):
    """NEUTRAL -> NEUTRAL + 0.6 rad on joint 0, a 6 cm cube under the gripper half way along the straight line's sweep."""
    start = panda.NEUTRAL.copy() if start is None else start
    if goal is None:
        goal = panda.NEUTRAL.copy()
        goal[0] += 0.6
    kw = {}
    if box:
        kw = {"cuboid_centers": np.array([[0.29, 0.0975, 0.47]]), "cuboid_dims": np.array([[0.06, 0.06, 0.06]]),
                  "cuboid_quats": np.array([[1.0, 0.0, 0.0, 0.0]])}
    return io.ProblemSpec(
        scene_type="tabletop", problem_type="neutral_start", start=start,
        goal_position=np.array([0.5, 0.0, 0.4]), goal_quat_wxyz=np.array([0.0, 1.0, 0.0, 0.0]), goal_q=goal,
        target_volume=io.default_target_volume(np.array([0.5, 0.0, 0.4])), **kw)


@pytest.fixture(scope="module")
def planner():
    return chomp.ChompPlanner(CFG)


def _obstacles(planner, spec):
    return planner.obstacles(io.to_problem(spec).scene)


@jax.jit
def _sum_of_costs(traj, obstacles, t, robot, boxes):
    return costs.sum_of_costs(traj, obstacles, t, CFG.costs, robot, boxes)


def _J(planner, spec, traj, t):
    """J of a trajectory from the cost module (independent of the optimiser)."""
    return float(_sum_of_costs(jnp.asarray(traj, jnp.float32), _obstacles(planner, spec), jnp.asarray(t),
                               planner.robot, planner.boxes))


# ----------------------------------------------------------------------------- smoothness algebra


def test_smoothness_inverse_matches_numpy():
    for h in (3, 4, 10, 50):
        np.testing.assert_allclose(chomp.smoothness_inverse(h), np.linalg.inv(chomp.smoothness_matrix(h)), atol=1e-10)


def test_smoothness_gradient_matches_autodiff():
    x = jax.random.normal(jax.random.PRNGKey(0), (H, 7))
    g = jax.grad(chomp.smoothness)(x)[1:-1]
    np.testing.assert_allclose(chomp.smoothness_gradient(x), g, rtol=1e-5, atol=1e-5)
    # S(x) = sum_d x_d^T A x_d + 2 b_d^T x_d + c_d over the interior: check A against the quadratic form
    A = chomp.smoothness_matrix(H)
    xi = np.asarray(x, np.float64)
    v = np.zeros_like(xi)
    v[1:-1] = np.random.default_rng(1).normal(size=(H - 2, 7))
    second = (float(chomp.smoothness(jnp.asarray(xi + v))) - 2 * float(chomp.smoothness(jnp.asarray(xi)))
              + float(chomp.smoothness(jnp.asarray(xi - v)))) / 2
    np.testing.assert_allclose(second, np.einsum("id,ij,jd->", v[1:-1], A, v[1:-1]), rtol=1e-4)


# ----------------------------------------------------------------------------- optimiser


@pytest.fixture(scope="module")
def toy(planner):
    spec = _spec()
    r = planner.optimise(spec.start, spec.goal_q, _obstacles(planner, spec), jax.random.PRNGKey(0))
    return spec, r


def test_lowers_J_on_box_in_the_way(planner, toy):
    spec, r = toy
    line = np.linspace(0, 1, H)[:, None] * (spec.goal_q - spec.start) + spec.start
    J_line0, J_line1 = _J(planner, spec, line, 0), _J(planner, spec, line, CFG.cost_step)
    assert J_line0 > 1e-3, "the toy box must lie on the straight line's sweep"
    b = int(r.best)
    J_end = _J(planner, spec, r.trajectories[b], 0)
    np.testing.assert_allclose(r.final_cost[b], J_end, rtol=1e-4, atol=1e-7)
    assert J_end < 0.5 * J_line0, (J_end, J_line0)
    # restart 0 starts on the line: its recorded history begins at the line's F and J
    S_line = float(np.sum(np.diff(line, axis=0) ** 2))
    np.testing.assert_allclose(r.cost[0, 0], J_line1, rtol=1e-4)
    np.testing.assert_allclose(r.objective[0, 0], CFG.lambda_smooth * S_line + J_line1, rtol=1e-4)
    assert r.objective.shape == (CFG.restarts, CFG.iterations + 1)
    assert np.all(r.objective[:, -1] < r.objective[:, 0])
    # best = lowest J at t = 0
    assert r.final_cost[b] == r.final_cost.min()
    # keep_best: each restart returns its iterate of lowest (J at cost_step, F), recomputed here
    for k in range(CFG.restarts):
        it = int(r.iteration[k])
        np.testing.assert_allclose(_J(planner, spec, r.trajectories[k], CFG.cost_step), r.cost[k].min(), rtol=1e-4,
                                   atol=1e-9)
        np.testing.assert_allclose(r.final_objective[k], r.objective[k, it], rtol=1e-6)
        assert r.cost[k, it] == r.cost[k].min()


def test_endpoints_fixed_and_limits(toy):
    spec, r = toy
    np.testing.assert_array_equal(r.trajectories[:, 0], np.broadcast_to(spec.start.astype(np.float32), (CFG.restarts, 7)))
    np.testing.assert_array_equal(r.trajectories[:, -1], np.broadcast_to(spec.goal_q.astype(np.float32), (CFG.restarts, 7)))
    assert np.all(within_limits(r.trajectories.reshape(-1, 7), tol=1e-6))  # float32 rounding of the limits


def test_joint_limits_clip_active(planner):
    # start and goal at joint 0's upper limit: the noisy restarts push half their waypoints past it
    q = panda.NEUTRAL.copy()
    q[0] = panda.JOINT_LIMITS[0, 1]
    spec = _spec(box=False, start=q, goal=q.copy())
    lo, hi = jnp.asarray(panda.JOINT_LIMITS[:, 0], jnp.float32), jnp.asarray(panda.JOINT_LIMITS[:, 1], jnp.float32)
    inits = np.asarray(jax.jit(chomp.initial_trajectories)(jnp.asarray(q, jnp.float32), jnp.asarray(q, jnp.float32),
                                                           jax.random.PRNGKey(1), CFG))
    assert np.all(inits >= np.asarray(lo) - 1e-7) and np.all(inits <= np.asarray(hi) + 1e-7)
    assert np.any(inits[1:, 1:-1, 0] == np.float32(panda.JOINT_LIMITS[0, 1])), "clipping never engaged"
    assert np.any(inits[1:, 1:-1, 0] < np.float32(panda.JOINT_LIMITS[0, 1]) - 1e-3), "noise missing"
    r = planner.optimise(q, q, _obstacles(planner, spec), jax.random.PRNGKey(1))
    assert np.all(within_limits(r.trajectories.reshape(-1, 7), tol=1e-6))  # float32 rounding of the limits


def test_deterministic_for_a_key(planner, toy):
    spec, r = toy
    ob = _obstacles(planner, spec)
    r2 = planner.optimise(spec.start, spec.goal_q, ob, jax.random.PRNGKey(0))
    np.testing.assert_array_equal(r.trajectories, r2.trajectories)
    np.testing.assert_array_equal(r.objective, r2.objective)
    r3 = planner.optimise(spec.start, spec.goal_q, ob, jax.random.PRNGKey(7))
    assert not np.array_equal(r.trajectories[1:], r3.trajectories[1:])  # noisy restarts depend on the key
    np.testing.assert_array_equal(r.trajectories[0], r3.trajectories[0])  # restart 0 is the plain line


def test_no_obstacles_gives_straight_line(planner):
    spec = _spec(box=False)
    r = planner.optimise(spec.start, spec.goal_q, _obstacles(planner, spec), jax.random.PRNGKey(2))
    line = np.linspace(0, 1, H)[:, None] * (spec.goal_q - spec.start) + spec.start
    np.testing.assert_allclose(r.trajectories[0], line, atol=1e-5)  # from the line: never moves
    np.testing.assert_allclose(r.trajectories[1:], np.broadcast_to(line, (CFG.restarts - 1, H, 7)), atol=1e-4)
    assert np.all(r.cost == 0.0) and np.all(r.final_cost == 0.0)
    np.testing.assert_allclose(r.smoothness[:, -1], np.sum(np.diff(line, axis=0) ** 2), rtol=1e-4)


@pytest.mark.parametrize("kw, match", [
    ({"iterations": 0}, "iterations"), ({"eta": 0.0}, "eta"), ({"lambda_smooth": -1.0}, "lambda_smooth"),
    ({"lambda_smooth": 3.0, "eta": 2.0}, "diverges"), ({"max_step_rad": 0.0}, "max_step_rad"),
    ({"cost_step": 300}, "cost_step"), ({"cost_step": -1}, "cost_step"), ({"restarts": 0}, "restarts"),
    ({"noise_std_rad": -0.1}, "noise_std_rad"), ({"horizon": 2}, "horizon"), ({"iterations": 2.5}, "iterations"),
])
def test_bad_config_raises(kw, match):
    with pytest.raises(ValueError, match=match):
        chomp.ChompConfig(**kw)


def test_planner_horizon_mismatch_raises():
    from socdiff_jax import planner as planner_lib

    with pytest.raises(ValueError, match="horizon"):
        chomp.ChompPlanner(CFG, planner_lib.PlannerConfig(horizon=50))


# ----------------------------------------------------------------------------- planner wrapper


def test_plan_first_valid_in_cost_order_and_evaluate(planner, toy, tmp_path):
    spec, _ = toy
    res = planner.plan(spec, jax.random.PRNGKey(5))
    assert res.trajectory.shape == (H, 7) and res.costs.shape == (CFG.restarts,) and not res.goal_from_ik
    np.testing.assert_allclose(res.trajectory[0], spec.start, atol=1e-6)
    np.testing.assert_allclose(res.trajectory[-1], spec.goal_q, atol=1e-6)
    # independent re-check of every restart with a fresh MuJoCo checker, in (J at t=0, F) order
    _, key_init = jax.random.split(jax.random.PRNGKey(5))
    again = planner.optimise(spec.start, spec.goal_q, _obstacles(planner, spec), key_init)
    np.testing.assert_array_equal(res.candidates, again.trajectories)
    checker = MeshChecker(io.to_problem(spec).scene)
    valid = [checker.check_trajectory(np.asarray(x, np.float64), resolution_rad=0.05).valid for x in again.trajectories]
    order = list(np.lexsort((again.final_objective, again.final_cost)))
    first = next((int(i) for i in order if valid[i]), None)
    if first is None:
        assert not res.success and res.index == order[0]
    else:
        assert res.success and res.index == first and res.num_checked == order.index(first) + 1
    assert set(res.timings) == {"ik", "chain", "check", "total"}
    # evaluate() scores it in the planner's summary format
    s = evaluate.evaluate([spec], planner, jax.random.PRNGKey(5), tmp_path / "chomp", chunk=1, progress=False,
                          meta={"variant": "chomp"})
    d = json.loads((tmp_path / "chomp" / "summary.json").read_text())
    assert d["format"] == evaluate.SUMMARY_FORMAT and d["overall"]["n"] == 1 and s["complete"]
    rec = evaluate.read_results(tmp_path / "chomp")[0]
    assert rec["planner_success"] == res.success
    if res.success:
        assert rec["collision_free"] and rec["self_collision_free"] and rec["success_paper"]
