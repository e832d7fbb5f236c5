"""bench_goal.py: a plan's stage before the chain, part by part, on a tiny planner."""
import jax
import numpy as np
import pytest

from script_module import load
from socdiff_jax import guidance, planner
from socdiff_jax.robot import panda
from socdiff_jax.scene import io
from tiny_model import tiny_loaded_model

bench_goal = load("benchmarks/bench_goal.py")


def _pose_spec():  # a goal pose only: the stage runs the IK
    return io.ProblemSpec(
        scene_type="tabletop", problem_type="neutral_start", start=panda.NEUTRAL.copy(),
        goal_position=np.array([0.5, 0.0, 0.4]), goal_quat_wxyz=np.array([0.0, 1.0, 0.0, 0.0]), goal_q=None,
        target_volume=io.default_target_volume(np.array([0.5, 0.0, 0.4])),
        cuboid_centers=np.array([[0.45, 0.3, 0.45]]), cuboid_dims=np.array([[0.15, 0.15, 0.15]]),
        cuboid_quats=np.array([[1.0, 0.0, 0.0, 0.0]]))


def test_each_part_is_timed_and_the_stage_finds_plans_goal():
    p = planner.Planner(model=tiny_loaded_model(8, 8), cfg=planner.PlannerConfig(
        guidance=guidance.GuidanceConfig(K=4), horizon=8, obstacle_bucket=16, ik_seeds=8))
    spec = _pose_spec()
    parts = bench_goal.time_parts(p, spec, jax.random.PRNGKey(0), repeats=2)
    assert list(parts) == list(bench_goal.PARTS)
    assert all(np.isfinite(v) and v > 0 for v in parts.values())
    # the stage the bench times is plan's: the same goal as a plan with the same key
    r = p.plan(spec, jax.random.PRNGKey(0))
    p._checkers = {}
    prob = p._as_problem(spec)
    goal = p.goal(prob, jax.random.split(jax.random.PRNGKey(0))[0], p.obstacles(prob.scene))[0]
    np.testing.assert_array_equal(goal, r.goal_q)


def test_bad_arguments_are_refused(tmp_path):
    with pytest.raises(SystemExit):
        bench_goal.main(["--set", "x.h5", "--out", str(tmp_path / "o.json"), "--ik-device", "tpu"])
    with pytest.raises(SystemExit):
        bench_goal.main(["--set", "x.h5", "--out", str(tmp_path / "o.json"), "--repeats", "0"])
