"""Planner: selection by J and mesh check, determinism, IK goal filter, one compile per batch shape.

Uses a tiny random U-Net (K=4, H=8, T=8), the real sum of costs and the real MuJoCo mesh checker.
"""
import dataclasses
import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from socdiff_jax import guidance, planner
from socdiff_jax.check import MeshChecker
from socdiff_jax.robot import panda
from socdiff_jax.scene import io
from tiny_model import tiny_loaded_model

K, H, T = 4, 8, 8


@pytest.fixture(scope="module")
def tiny_model():
    return tiny_loaded_model(H, T)


def _spec(box_x=0.45, goal_offset=0.6):
    start = panda.NEUTRAL.copy()
    goal = panda.NEUTRAL.copy()
    goal[0] += goal_offset
    return io.ProblemSpec(
        scene_type="tabletop", problem_type="neutral_start", start=start,
        goal_position=np.array([0.5, 0.0, 0.4]), goal_quat_wxyz=np.array([0.0, 1.0, 0.0, 0.0]), goal_q=goal,
        target_volume=io.default_target_volume(np.array([0.5, 0.0, 0.4])),
        cuboid_centers=np.array([[box_x, 0.3, 0.45]]), cuboid_dims=np.array([[0.15, 0.15, 0.15]]),
        cuboid_quats=np.array([[1.0, 0.0, 0.0, 0.0]]))


def _cfg(**kw):
    # clip x0_hat to the normalised box: a random net's samples stay within the joint ranges
    return planner.PlannerConfig(guidance=guidance.GuidanceConfig(K=K, clip_x0=True, **kw), horizon=H)


@pytest.fixture(scope="module")
def plan_and_planner(tiny_model):
    p = planner.Planner(cfg=_cfg(w=0.5, start=T), model=tiny_model)
    spec = _spec()
    r = p.plan(spec, jax.random.PRNGKey(3))
    return p, spec, r


def test_plan_selects_first_valid_in_cost_order(plan_and_planner):
    p, spec, r = plan_and_planner
    assert r.trajectory.shape == (H, 7) and r.costs.shape == (K,) and r.u_curve.shape == (T,)
    np.testing.assert_allclose(r.trajectory[0], spec.start, atol=1e-5)
    np.testing.assert_allclose(r.trajectory[-1], spec.goal_q, atol=1e-5)
    assert r.start_step == T and not r.goal_from_ik
    # independent re-check: re-run the chain's candidates (plan()'s executable: its int start as a traced leaf)
    # through a fresh MuJoCo checker
    res = p._chain_jit(p.model.params, jnp.asarray(spec.start, jnp.float32), jnp.asarray(spec.goal_q, jnp.float32),
                       p.obstacles(io.to_problem(spec).scene), jax.random.split(
                           jax.random.PRNGKey(3))[1], guidance.with_traced_start(p.cfg.guidance))
    checker = MeshChecker(io.to_problem(spec).scene)
    valid = [checker.check_trajectory(np.asarray(x, np.float64)).valid for x in res.trajectories]
    order = np.argsort(np.asarray(res.cost), kind="stable")
    first = next((int(i) for i in order if valid[i]), None)
    if first is None:
        assert not r.success and r.index == int(order[0])
    else:
        assert r.success and r.index == first and r.num_checked == list(order).index(first) + 1
    np.testing.assert_array_equal(r.trajectory, np.asarray(res.trajectories[r.index], np.float64))
    assert set(r.timings) == {"ik", "chain", "check", "total"}


def test_plan_deterministic(plan_and_planner):
    p, spec, r = plan_and_planner
    r2 = p.plan(spec, jax.random.PRNGKey(3))
    np.testing.assert_array_equal(r.trajectory, r2.trajectory)
    np.testing.assert_array_equal(r.costs, r2.costs)


def test_plan_of_a_spec_equals_the_plan_of_its_device_problem(plan_and_planner):
    # a spec's arrays stay on the host (io.problem_arrays); a Problem of device arrays is fetched for the host
    # stage: both give the same boxes, goal and plan
    p, spec, r = plan_and_planner
    host, dev = io.problem_arrays(spec), io.to_problem(spec)
    for a, b in zip(jax.tree_util.tree_leaves(p.obstacles(host.scene)), jax.tree_util.tree_leaves(p.obstacles(dev.scene))):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    r2 = p.plan(dev, jax.random.PRNGKey(3))
    np.testing.assert_array_equal(r.trajectory, r2.trajectory)
    np.testing.assert_array_equal(r.costs, r2.costs)
    assert (r.index, r.success, r.num_checked) == (r2.index, r2.success, r2.num_checked)


class _NeverValid:
    def __init__(self, scene):
        self.calls = 0

    def check_trajectory(self, w, resolution_rad=None):
        self.calls += 1
        return type("R", (), {"valid": False})()


def test_none_pass_returns_lowest_cost(plan_and_planner):
    p, spec, _ = plan_and_planner
    p._checker_factory = _NeverValid  # same planner, same executable: only the checker differs
    try:
        r = p.plan(spec, jax.random.PRNGKey(3))
    finally:
        p._checker_factory = None
    assert not r.success and r.num_checked == K
    assert r.index == int(np.argmin(r.costs))
    assert r.index == int(np.argmin(r.costs)) and "success False" in r.message


class _ReportOnly:
    """A MeshChecker seen through check_trajectory alone: the planner's path before trajectory_valid."""

    def __init__(self, scene):
        self._c = MeshChecker(scene)

    def check_trajectory(self, w, resolution_rad=None):
        return self._c.check_trajectory(w, resolution_rad=resolution_rad)


def test_selection_is_the_same_with_the_verdict_only_check(plan_and_planner):
    """The final selection through MeshChecker.trajectory_valid (the planner's default) picks the candidate,
    verdict and count that check_trajectory(...).valid picks, over candidate sets that pass early, late and never."""
    p, _, _ = plan_and_planner
    free = io.to_problem(_spec(box_x=0.5)).scene
    walled = io.to_problem(_spec().replace(cuboid_centers=np.array([[0.45, 0.0, 0.45]]),  # the whole reach blocked
                                           cuboid_dims=np.array([[0.5, 1.2, 0.5]]))).scene
    rng = np.random.default_rng(3)
    base = np.linspace(panda.NEUTRAL, panda.NEUTRAL + np.array([1.2, 0.4, 0, -0.3, 0, 0.3, 0]), 12)
    answers = []
    for scene, spread in ((free, 0.05), (free, 0.6), (free, 1.5), (walled, 0.3)):
        trajs = base + rng.normal(0, spread, (40, 1, 7)) * np.sin(np.linspace(0, np.pi, 12))[None, :, None]
        cost = rng.random(40)
        got = []
        for factory in (None, _ReportOnly):
            p._checker_factory, p._checkers = factory, {}
            try:
                got.append(p._select(scene, trajs, cost))
            finally:
                p._checker_factory, p._checkers = None, {}
        assert got[0] == got[1], spread
        answers.append(got[0])
    assert any(a[1] for a in answers) and any(a[1] and a[2] > 1 for a in answers)  # passes, after rejecting some
    assert answers[-1][1:] == (False, 40)  # none passes: all checked, the lowest J returned


def test_guidance_lowers_real_cost(tiny_model, plan_and_planner):
    p, spec, _ = plan_and_planner
    prob = io.to_problem(spec)
    ob = p.obstacles(prob.scene)  # the bucketed boxes plan() uses: the same executable
    start, goal = jnp.asarray(spec.start, jnp.float32), jnp.asarray(spec.goal_q, jnp.float32)
    got = []
    for w in (0.0, 0.5):
        # w is a traced leaf: plan()'s executable (its int start a leaf too) serves both
        g = guidance.with_traced_start(p.cfg.guidance.replace(w=w))
        got.append([float(jnp.mean(p._chain_jit(p.model.params, start, goal, ob, k, g).cost))
                    for k in jax.random.split(jax.random.PRNGKey(0), 2)])
    assert p.trace_count == 1
    j_off, j_on = np.mean(got[0]), np.mean(got[1])
    assert j_off > 0 and j_on < 0.7 * j_off, (got,)


def test_select_ik_goal_filter():
    q = np.array([[0.0] * 7, [1.0] * 7, [0.5] * 7, [0.1] * 7])
    ok = np.array([True, True, True, False])
    iv = np.array([0.0100, 0.0101, 0.0005, 0.0])
    # lowest ok IV 0.0005 -> keep IV <= 0.0013: only row 2, although row 3 is nearer and lower (not ok)
    assert planner.select_ik_goal(q, ok, iv, np.zeros(7), 0.0008) == 2
    iv2 = np.array([0.0, 0.0007, 0.0009, 0.0])
    # rows 0, 1 within tolerance; nearest to start 0.9 is row 1
    assert planner.select_ik_goal(q, ok, iv2, np.full(7, 0.9), 0.0008) == 1
    assert planner.select_ik_goal(q, np.zeros(4, bool), iv, np.zeros(7), 0.0008) == -1


def test_missing_default_model_is_clear(tmp_path):
    with pytest.raises(FileNotFoundError, match="config.json"):
        planner.Planner(model_dir=tmp_path)


@pytest.mark.slow
def test_plan_batch_one_compile_per_shape(tiny_model):
    p = planner.Planner(cfg=_cfg(w=0.5, start=T), model=tiny_model)
    specs = [_spec(0.45, 0.6), _spec(0.5, -0.5), _spec(0.4, 0.3)]
    key = jax.random.PRNGKey(1)
    r2 = p.plan_batch(specs[:2], key)
    assert p.trace_count == 1
    p.plan_batch(specs[1:], jax.random.PRNGKey(2))  # other problems, same P
    assert p.trace_count == 1
    p.plan_batch(specs, key)  # new P
    assert p.trace_count == 2
    # member i equals a single plan with the i-th split key
    for i, k in enumerate(jax.random.split(key, 2)):
        ri = p.plan(specs[i], k)
        np.testing.assert_allclose(r2[i].costs, ri.costs, rtol=1e-4, atol=1e-7)
        np.testing.assert_allclose(r2[i].trajectory, ri.trajectory, atol=1e-4)


def test_batched_goals_equal_one_by_one(plan_and_planner):
    """plan_batch's one vmapped IK gives each problem the goal `goal` gives it alone (same key),
    a goal configuration passes through, and a scene whose box covers the poses keeps its own filter."""
    from socdiff_jax.scene.io import right_gripper_pose

    p, _, _ = plan_and_planner
    specs = []
    for off, box_x in ((0.6, 0.45), (-0.5, 0.9), (0.3, 0.2)):
        s = _spec(box_x, off)
        pos, quat = right_gripper_pose(s.goal_q)
        specs.append(s.replace(goal_q=None, goal_position=pos, goal_quat_wxyz=quat))
    specs.insert(1, _spec())  # a goal configuration among the poses
    problems = [io.to_problem(s) for s in specs]
    keys = jax.random.split(jax.random.PRNGKey(7), len(problems))
    p._checkers = {}
    batched = p.goals(problems, keys, p.obstacles([q.scene for q in problems]))
    for prob, k, (qb, from_ik, ok) in zip(problems, keys, batched):
        q1, from_ik1, ok1 = p.goal(prob, k)
        assert (from_ik, ok) == (from_ik1, ok1)
        np.testing.assert_allclose(qb, q1, atol=1e-4)
    assert not batched[1][1]
    np.testing.assert_allclose(batched[1][0], specs[1].goal_q, atol=1e-6)
    assert all(b[1] and b[2] for i, b in enumerate(batched) if i != 1)


def test_ik_on_the_cpu_device_gives_the_same_goals(plan_and_planner):
    """PlannerConfig.ik_device "cpu" runs the goal's IK and IV filter on the host's CPU device (beside a GPU
    chain); here, where the CPU is the default device, the goals are the default's bit for bit, one by one and
    batched, and the robot copy the IK reads lives on the CPU device."""
    from socdiff_jax.scene.io import right_gripper_pose

    p, _, _ = plan_and_planner
    q = p.with_host(ik_device="cpu")  # its own IK placement, the same compiled chains
    dev, robot = q._ik_placement()
    assert dev.platform == "cpu" and q._ik_placement()[1] is robot  # made once
    assert {d.platform for leaf in jax.tree_util.tree_leaves(robot) for d in leaf.devices()} == {"cpu"}
    assert p._ik_placement() == (None, p.robot)
    specs = []
    for off, box_x in ((0.6, 0.45), (-0.5, 0.9)):
        s = _spec(box_x, off)
        pos, quat = right_gripper_pose(s.goal_q)
        specs.append(s.replace(goal_q=None, goal_position=pos, goal_quat_wxyz=quat))
    problems = [io.to_problem(s) for s in specs]
    keys = jax.random.split(jax.random.PRNGKey(7), len(problems))
    for h in (p, q):
        h._checkers = {}
    obstacles = p.obstacles([x.scene for x in problems])
    for a, b in zip(p.goals(problems, keys, obstacles), q.goals(problems, keys, obstacles)):
        np.testing.assert_array_equal(a[0], b[0])
        assert a[1:] == b[1:]
    for prob, k in zip(problems, keys):
        a, b = p.goal(prob, k), q.goal(prob, k)
        np.testing.assert_array_equal(a[0], b[0])
        assert a[1:] == b[1:] and a[2]
    # a batch's keys: split on the CPU device for the CPU IK, the chain's sent to the default device; the same
    # bits as the default's split, and the whole batch plans the same
    key = jax.random.PRNGKey(11)
    (ik_p, ch_p), (ik_q, ch_q) = p._batch_keys(key, 3), q._batch_keys(key, 3)
    np.testing.assert_array_equal(np.asarray(ik_p), np.asarray(ik_q))
    np.testing.assert_array_equal(np.asarray(ch_p), np.asarray(ch_q))
    assert {d.platform for d in ik_q.devices()} == {"cpu"} and ch_q.devices() == {planner._default_device()}
    for a, b in zip(p.plan_batch(specs, key), q.plan_batch(specs, key)):
        np.testing.assert_array_equal(a.trajectory, b.trajectory)
        assert (a.index, a.success, a.start_step) == (b.index, b.success, b.start_step)
    with pytest.raises(ValueError, match="ik_device"):
        planner.PlannerConfig(ik_device="gpu")


def test_ik_device_auto_takes_the_cpu_beside_an_accelerator(plan_and_planner, monkeypatch):
    # "auto", the default: the default device on a CPU-only machine (no robot copy), the CPU device where the
    # default device is an accelerator
    import dataclasses
    import types

    p, _, _ = plan_and_planner
    assert planner.PlannerConfig().ik_device == "auto"
    auto = planner.Planner(cfg=dataclasses.replace(p.cfg, ik_device="auto"), model=p.model)
    assert auto._ik_placement() == (None, auto.robot)
    monkeypatch.setattr(planner, "_default_device", lambda: types.SimpleNamespace(platform="gpu"))
    beside = planner.Planner(cfg=dataclasses.replace(p.cfg, ik_device="auto"), model=p.model)
    dev, robot = beside._ik_placement()
    assert dev.platform == "cpu" and robot is not beside.robot
    default = planner.Planner(cfg=dataclasses.replace(p.cfg, ik_device="default"), model=p.model)
    assert default._ik_placement() == (None, default.robot)


@pytest.mark.slow
def test_goal_pose_through_ik(tiny_model):
    from socdiff_jax.scene.io import right_gripper_pose

    spec = _spec()
    pos, quat = right_gripper_pose(spec.goal_q)
    spec = spec.replace(goal_q=None, goal_position=pos, goal_quat_wxyz=quat)
    p = planner.Planner(cfg=_cfg(w=0.5, start=T), model=tiny_model)
    r = p.plan(spec, jax.random.PRNGKey(0))
    assert r.goal_from_ik and r.ik_ok
    pos2, quat2 = right_gripper_pose(r.goal_q)
    assert np.linalg.norm(pos2 - pos) < 1e-3
    np.testing.assert_allclose(r.trajectory[-1], r.goal_q, atol=1e-5)


def test_one_checker_per_scene_and_plan_call(plan_and_planner):
    p, spec, _ = plan_and_planner
    built = []

    def factory(scene):
        built.append(scene)
        return MeshChecker(scene)

    p._checker_factory, p._checkers = factory, {}
    try:
        a, b = io.to_problem(spec).scene, io.to_problem(_spec(0.5)).scene
        assert p._checker(a) is p._checker(a) and len(built) == 1  # IK filter and selection share it
        assert p._checker(b) is not p._checker(a) and len(built) == 2
    finally:
        p._checker_factory, p._checkers = None, {}


def test_time_table_gives_the_same_plan(tiny_model, plan_and_planner):
    """The time projections computed once before the loops (PlannerConfig.time_table, the default)
    give the plan the network's own time path gives. The two are different XLA programs, so they agree
    to rounding, amplified by the guided chain: bit for bit on the Intel CPUs this suite first ran on,
    up to about 5e-3 rad on an AMD EPYC (no AVX-512)."""
    import dataclasses

    p, spec, r = plan_and_planner
    assert p.cfg.time_table
    off = planner.Planner(cfg=dataclasses.replace(_cfg(w=0.5, start=T), time_table=False), model=tiny_model)
    r_off = off.plan(spec, jax.random.PRNGKey(3))
    np.testing.assert_allclose(r.trajectory, r_off.trajectory, atol=2e-2)
    np.testing.assert_allclose(r.costs, r_off.costs, rtol=2e-2, atol=1e-4)
    np.testing.assert_allclose(r.u_curve, r_off.u_curve, rtol=2e-2)
    assert r.start_step == r_off.start_step


def test_with_host_shares_the_compiled_chains_and_keeps_what_they_read(plan_and_planner):
    """Planner.with_host: other host-side settings on the same compiled chains (a plan through it traces
    nothing new and gives the same plan), its own host state; the fields the chains read cannot change."""
    p, spec, r = plan_and_planner
    n = p.trace_count
    q = p.with_host(max_checks=2, check_resolution_rad=0.1)
    assert q.cfg.max_checks == 2 and q.cfg.costs is p.cfg.costs and q.model is p.model
    assert q._checkers == {} and q._pool is None and q._chain_jit is p._chain_jit
    ik_programs = p._ik_one._cache_size()
    rq = q.plan(spec, jax.random.PRNGKey(3))
    assert p.trace_count == q.trace_count == n  # served by the chain p compiled; one count for both
    assert q._ik_one is p._ik_one and p._ik_one._cache_size() == ik_programs >= 1  # and by p's IK program
    q.plan_batch([spec] * 5, jax.random.PRNGKey(4))  # P = 5, a shape no test here plans: one compile, both count it
    assert p.trace_count == q.trace_count == n + 1
    np.testing.assert_array_equal(rq.costs, r.costs)
    assert rq.start_step == r.start_step and rq.num_checked <= 2
    for field, value in (("horizon", H + 1), ("time_table", False), ("costs", p.cfg.costs)):
        with pytest.raises(ValueError, match=f"cannot change {field}"):
            p.with_host(**{field: value})
    with pytest.raises(TypeError):
        p.with_host(no_such_field=1)
    assert set(planner.CHAIN_FIELDS) <= {f.name for f in dataclasses.fields(planner.PlannerConfig)}


def test_fixed_starts_share_one_compile(tiny_model):
    # the planner carries an int start as a traced leaf (guidance.with_traced_start): a sweep over
    # fixed starts compiles once, and each plan still starts guidance at its own step
    p = planner.Planner(cfg=_cfg(w=0.5, start=2), model=tiny_model)
    spec, key = _spec(), jax.random.PRNGKey(4)
    steps = []
    for s in (2, 5, 7):
        p.cfg = dataclasses.replace(p.cfg, guidance=p.cfg.guidance.replace(start=s))
        steps.append(p.plan(spec, key).start_step)
    assert p.trace_count == 1
    assert steps == [2, 5, 7]


def test_variant_config_names_guidance_and_costs():
    from socdiff_jax import costs as costs_lib
    from socdiff_jax import guidance as G
    from socdiff_jax import planner as P

    c = P.variant_config("fixed:32+gclip:1", K=8, obstacle_bucket=16, kernel="pallas")
    assert c.guidance == G.variant("fixed:32+gclip:1", K=8) and c.obstacle_bucket == 16
    assert c.costs == costs_lib.CostConfig(kernel="pallas")  # the paper's J unless named
    assert P.variant_config("dynamic", K=8) == P.PlannerConfig(guidance=G.GuidanceConfig(K=8, step_space="model",
                                                                                          w=G.PAPER_W))
    assert P.variant_config("dynamic+rad+w:0.008333", K=8) == P.PlannerConfig(guidance=G.GuidanceConfig(K=8))  # by name
    assert P.variant_config("dynamic+rad", K=8, w=0.02).guidance.w == 0.02  # a field given replaces the name's
    n = P.variant_config("dynamic%norm", K=8).costs
    assert n.apply_normalization and not n.apply_scales
    assert P.variant_config("dynamic%edmp", K=8).costs == costs_lib.CostConfig.edmp()
    with pytest.raises(ValueError, match="cost variant"):
        P.variant_config("dynamic%nrm")
    with pytest.raises(ValueError, match="variant"):
        P.variant_config("dynamc%norm")


def test_failed_plan_says_how_far_candidates_leave_the_limits():
    import types

    from socdiff_jax import evaluate as ev
    from socdiff_jax import planner as P
    from socdiff_jax.check import limit_excess
    from socdiff_jax.robot import panda

    lo, hi = panda.JOINT_LIMITS[:, 0], panda.JOINT_LIMITS[:, 1]
    q = np.tile(panda.NEUTRAL, (3, 4, 1))
    q[1, 2, 0] = hi[0] + 0.5  # candidate 1: joint 0 half a radian over
    q[2, 1, 3] = lo[3] - 2.0  # candidate 2: joint 3 two radians under
    np.testing.assert_allclose(limit_excess(q).max(axis=1), [0.0, 0.5, 2.0], atol=1e-12)
    assert np.isnan(limit_excess(np.full((1, 7), np.nan)))[0]
    r = types.SimpleNamespace(cost=np.array([0.3, 0.1, 0.2]), trajectories=q, start_step=200,
                              u_curve=np.ones(8), u_ema_curve=np.ones(8))
    res = P.Planner._result(None, r, 1, False, 3, q[0, -1], True, True, {"total": 1.0})
    assert "1 of 3 candidates stay within the joint limits (the farthest goes 2 rad outside)" in res.message
    ok = P.Planner._result(None, r, 0, True, 1, q[0, -1], True, True, {"total": 1.0})
    assert "joint limits" not in ok.message
    f = ev._plan_fields(res)
    assert f["candidates_within_limits"] == 1 and f["candidates"] == 3
    assert f["candidates_median_limit_excess_rad"] == pytest.approx(0.5)


def test_ensemble_plan_takes_u_t_from_the_guide_pass(tiny_model, monkeypatch):
    """The planner's ensemble passes guide_cost_total: its candidates are the bits of the chain that evaluates J a
    second time, and its U_t on guided steps matches that chain's (the guide pass's J is cost_fn's sum)."""
    spec = dataclasses.replace(_spec(), cuboid_centers=np.array([[0.45, 0.0, 0.5], [0.3, 0.25, 0.3]]),
                               cuboid_dims=np.array([[0.3, 0.3, 0.3], [0.2, 0.2, 0.2]]),
                               cuboid_quats=np.array([[1.0, 0.0, 0.0, 0.0]] * 2))
    cfg = _cfg(w=0.5, start=T, mode="ensemble")
    cfg = dataclasses.replace(cfg, guidance=cfg.guidance.replace(K=12))  # every guide has a candidate
    new = planner.Planner(cfg=cfg, model=tiny_model).plan(spec, jax.random.PRNGKey(5))
    chain = guidance.sample_chain

    def second_pass(*a, guide_cost_fn, guide_cost_total, **kw):  # as before: the guide cost alone, cost_fn again
        assert guide_cost_total
        return chain(*a, guide_cost_fn=lambda q, t, i: guide_cost_fn(q, t, i)[0], guide_cost_total=False, **kw)

    monkeypatch.setattr(guidance, "sample_chain", second_pass)
    old = planner.Planner(cfg=cfg, model=tiny_model).plan(spec, jax.random.PRNGKey(5))
    np.testing.assert_array_equal(new.candidates, old.candidates)
    assert new.start_step == old.start_step == T and new.index == old.index
    np.testing.assert_allclose(new.u_curve, old.u_curve, rtol=1e-5)
    assert float(np.min(old.u_curve)) < 0.99 * 12  # the candidates' J differ, so U_t tells a wrong J apart


def test_a_single_guide_plan_guides_every_candidate_as_the_ensemble_guides_that_guides_slice(tiny_model):
    """mode single:I (the MPD-style baseline's one cost) guides all K candidates by guide I: with K = 12 the ensemble
    guides candidate k by guide k (guide_assignment), so single:I's candidate I is the ensemble's candidate I (same
    noise, same guide), and its other candidates are not (each was guided by another guide there)."""
    spec = dataclasses.replace(_spec(), cuboid_centers=np.array([[0.45, 0.0, 0.5], [0.3, 0.25, 0.3]]),
                               cuboid_dims=np.array([[0.3, 0.3, 0.3], [0.2, 0.2, 0.2]]),
                               cuboid_quats=np.array([[1.0, 0.0, 0.0, 0.0]] * 2))
    I = 3
    plans = {}
    for mode in ("ensemble", f"single:{I}"):
        cfg = _cfg(w=0.5, start=T, mode=mode)
        cfg = dataclasses.replace(cfg, guidance=cfg.guidance.replace(K=12))
        plans[mode] = planner.Planner(cfg=cfg, model=tiny_model).plan(spec, jax.random.PRNGKey(5))
    ens, one = plans["ensemble"].candidates, plans[f"single:{I}"].candidates
    np.testing.assert_allclose(one[I], ens[I], atol=1e-5)
    others = [k for k in range(12) if k != I]
    assert float(np.min(np.abs(one[others] - ens[others]).max(axis=(1, 2)))) > 1e-4


def test_lockstep_plan_batch_equals_the_while_batch_and_single_plans(tiny_model):
    """batch_chain "lockstep" (one scan of T steps) plans a dynamic-start batch as the vmapped while loops do, and
    each member as plan() does with its split key: same start step, the same chosen candidate to float rounding."""
    specs = [_spec(0.45, 0.6), _spec(0.5, -0.5), _spec(0.4, 0.3)]
    key = jax.random.PRNGKey(1)
    kw = {"w": 0.5, "start": "dynamic", "epsilon_rel": 0.05}
    out = {}
    for mode in ("while", "lockstep"):
        p = planner.Planner(cfg=dataclasses.replace(_cfg(**kw), batch_chain=mode), model=tiny_model)
        assert p.cfg.lockstep_batch() == (mode == "lockstep")
        out[mode] = p.plan_batch(specs, key)
    singles = [p.plan(s, k) for s, k in zip(specs, jax.random.split(key, len(specs)))]
    assert any(r.start_step > 0 for r in singles)
    for a, b, c in zip(out["while"], out["lockstep"], singles):
        assert a.start_step == b.start_step == c.start_step
        assert (a.index, a.success) == (b.index, b.success) == (c.index, c.success)
        np.testing.assert_allclose(b.costs, a.costs, rtol=1e-4, atol=1e-7)
        np.testing.assert_allclose(b.trajectory, c.trajectory, atol=1e-4)


def test_batch_chain_auto_is_lockstep_for_dynamic_starts_only():
    assert _cfg(start="dynamic").lockstep_batch()
    assert not _cfg(start=16).lockstep_batch() and not _cfg(start="off").lockstep_batch()
    assert not dataclasses.replace(_cfg(start="dynamic"), batch_chain="while").lockstep_batch()
    assert dataclasses.replace(_cfg(start=16), batch_chain="lockstep").lockstep_batch()
    with pytest.raises(ValueError, match="batch_chain"):
        dataclasses.replace(_cfg(), batch_chain="scan")


def test_a_single_guide_index_past_the_cost_configs_guides_is_refused():
    """mode single:I picks guide I by a one-hot, which is all zeros past the last guide: the chain would run
    unguided without a word, so the config refuses it and names the range."""
    cfg = _cfg(start=16)
    n = len(cfg.costs.guides)
    ok = dataclasses.replace(cfg, guidance=cfg.guidance.replace(mode=f"single:{n - 1}"))
    assert ok.guidance.mode == f"single:{n - 1}"
    for bad in (f"single:{n}", "single:x", "single:-1"):
        with pytest.raises(ValueError, match=f"0..{n - 1}"):
            dataclasses.replace(cfg, guidance=cfg.guidance.replace(mode=bad))


def test_oriented_obstacle_costs_plan_an_axis_aligned_scene_as_world_boxes(tiny_model):
    """CostConfig(obstacle_frame="oriented") reaches the chain (the obstacles carry their frames only then), and on
    a scene of axis-aligned boxes it plans what the world AABBs plan."""
    from socdiff_jax import costs

    spec = _spec()
    out = {}
    for frame in ("world", "oriented"):
        cfg = dataclasses.replace(_cfg(w=0.5, start=T), costs=costs.CostConfig(obstacle_frame=frame))
        p = planner.Planner(cfg=cfg, model=tiny_model)
        ob = p.obstacles(io.to_problem(spec).scene)
        assert (ob.rot is not None) == (frame == "oriented")
        out[frame] = p.plan(spec, jax.random.PRNGKey(3))
    a, b = out["world"], out["oriented"]
    assert a.start_step == b.start_step and a.index == b.index
    np.testing.assert_allclose(b.costs, a.costs, rtol=1e-5, atol=1e-9)
    np.testing.assert_allclose(b.trajectory, a.trajectory, atol=1e-5)
    assert P_variant_frame("dynamic%obb") == "oriented" and P_variant_frame("dynamic") == "world"


def P_variant_frame(name):
    return planner.variant_config(name, K=K).costs.obstacle_frame


def test_sample_steps_respace_the_chain_the_model_and_the_costs_see(tiny_model, plan_and_planner, monkeypatch):
    """GuidanceConfig.sample_steps: at T it plans what the default chain plans; at S < T the chain runs S steps
    (U_t over S, the start step among them) and asks the U-Net at the respaced timesteps, by the time table or
    by the network's own time path alike."""
    from socdiff_jax import diffusion
    from socdiff_jax import model as model_lib

    p, spec, r = plan_and_planner
    same = planner.Planner(cfg=_cfg(w=0.5, start=T, sample_steps=T), model=tiny_model).plan(spec, jax.random.PRNGKey(3))
    assert same.start_step == r.start_step and same.index == r.index
    np.testing.assert_allclose(same.trajectory, r.trajectory, atol=1e-6)
    np.testing.assert_allclose(same.costs, r.costs, rtol=1e-6, atol=1e-9)

    S = 4
    _, tau = diffusion.respace(tiny_model.diffusion_cfg, S)
    assert tau.tolist() == [1, 3, 6, 8]
    asked = []
    real = model_lib.time_projections

    def spy(params, cfg, t):
        jax.debug.callback(lambda v: asked.append(np.asarray(v).tolist()), t)  # the steps the chain runs with
        return real(params, cfg, t)

    monkeypatch.setattr(model_lib, "time_projections", spy)
    out = {}
    for table in (True, False):
        cfg = dataclasses.replace(_cfg(start="off", sample_steps=S), time_table=table)
        out[table] = planner.Planner(cfg=cfg, model=tiny_model).plan(spec, jax.random.PRNGKey(5))
    assert asked == [tau.tolist()]
    a, b = out[True], out[False]
    assert a.u_curve.shape == (S,) and a.start_step == 0 and a.candidates.shape == (K, H, 7)
    np.testing.assert_allclose(a.candidates, b.candidates, atol=1e-4)
    with pytest.raises(ValueError, match=r"\[2, T = 8\]"):
        planner.Planner(cfg=_cfg(start="off", sample_steps=T + 1), model=tiny_model).plan(spec, jax.random.PRNGKey(5))


def test_batch_checks_in_worker_processes_give_the_same_plans(tiny_model, plan_and_planner):
    # PlannerConfig.check_workers: a batch's selections in worker processes, each building its scene's model
    # from the obstacle arrays; the same candidates, order and test, so the same answers (on the same compiled
    # chains: Planner.with_host)
    specs = [_spec(box_x=x, goal_offset=g) for x, g in ((0.45, 0.6), (0.35, -0.5), (0.6, 0.9))]
    here = plan_and_planner[0]
    assert here.cfg == _cfg(w=0.5, start=T)
    pooled = here.with_host(check_workers=2)
    try:
        want = here.plan_batch(specs, jax.random.PRNGKey(5))
        got = pooled.plan_batch(specs, jax.random.PRNGKey(5))
        assert pooled._pool is not None and pooled._pool._procs and pooled._pool.fallbacks == 0  # workers checked
        for a, b in zip(want, got):
            assert (a.index, a.success, a.num_checked) == (b.index, b.success, b.num_checked)
            np.testing.assert_array_equal(a.trajectory, b.trajectory)
            assert b.timings["check"] > 0
        one = pooled.plan(specs[0], jax.random.PRNGKey(3))  # a lone plan checks in this process
        ref = here.plan(specs[0], jax.random.PRNGKey(3))
        assert (one.index, one.success) == (ref.index, ref.success)
    finally:
        pooled.close()
    assert pooled._pool is None
    with pytest.raises(ValueError, match="check_workers"):
        planner.PlannerConfig(check_workers=-1)
    with pytest.raises(ValueError, match="check_workers"):
        planner.PlannerConfig(check_workers=True)
    with pytest.raises(ValueError, match="checker_factory"):
        planner.Planner(cfg=dataclasses.replace(_cfg(), check_workers=1), model=tiny_model, checker_factory=MeshChecker)
    with pytest.raises(ValueError, match="check_workers"):
        planner.PlannerConfig(check_workers="many")


def test_auto_check_workers_none_on_a_cpu_machine_else_one_per_core_but_one_up_to_8(tiny_model, monkeypatch):
    assert [planner.auto_check_workers("cpu", n) for n in (2, 16, 64)] == [0, 0, 0]
    assert [planner.auto_check_workers("gpu", n) for n in (1, 2, 3, 4, 9, 12, 64)] == [0, 0, 2, 3, 8, 8, 8]
    assert planner.PlannerConfig().check_workers == "auto"
    p = planner.Planner(cfg=_cfg(), model=tiny_model)
    assert p.cfg.check_workers == "auto" and p.check_workers_count() == 0 and p._select_pool() is None  # this CPU
    from socdiff_jax import evaluate as ev

    assert ev._planner_records(p)[1]["check_workers_used"] == 0  # each evaluate call records the resolved count
    # beside an accelerator it resolves from the cores this process may use; a checker_factory keeps them here
    monkeypatch.setattr(planner, "_default_device", lambda: type("Dev", (), {"platform": "gpu"})())
    monkeypatch.setattr(planner, "_usable_cores", lambda: 4)
    assert p.check_workers_count() == 3
    assert ev._planner_records(p)[1]["check_workers"] == "auto" and ev._planner_records(p)[1]["check_workers_used"] == 3
    assert planner.Planner(cfg=_cfg(), model=tiny_model, checker_factory=MeshChecker).check_workers_count() == 0
    assert planner.Planner(cfg=dataclasses.replace(_cfg(), check_workers=0), model=tiny_model).check_workers_count() == 0


class _FailFirst:
    """A checker whose first `n` verdicts are invalid and the rest valid (one instance per scene and plan call,
    so the retry's checks after a first attempt of K invalid ones pass)."""

    n = K

    def __init__(self, scene):
        self.calls = 0

    def check_trajectory(self, w, resolution_rad=None):
        self.calls += 1
        return type("R", (), {"valid": self.calls > self.n})()


def _lone_chain(p, spec, key_chain, w):
    cfg = guidance.with_traced_start(p.cfg.guidance)
    return p._chain_jit(p.model.params, jnp.asarray(spec.start, jnp.float32), jnp.asarray(spec.goal_q, jnp.float32),
                        p.obstacles(io.to_problem(spec).scene), key_chain, cfg.replace(w=w))


def test_retry_plans_again_at_each_factor_of_w_where_none_passes(plan_and_planner):
    here, spec, first = plan_and_planner
    p = here.with_host(retry_w=(0.25, 2.0))  # the same compiled chains: w is a leaf, no new program
    traces = p.trace_count
    key = jax.random.PRNGKey(3)
    key_chain = jax.random.split(key)[1]
    p._checker_factory = _FailFirst
    r = p.plan(spec, key)
    assert p.trace_count == traces
    # the first attempt (K invalid verdicts) failed; the retry at w / 4 with key fold_in(chain key, 1) passed at
    # its lowest-J candidate
    want = _lone_chain(p, spec, jax.random.fold_in(key_chain, 1), 0.5 * 0.25)
    assert r.success and r.attempts == 2 and r.w_factor == 0.25
    assert r.index == int(np.argmin(np.asarray(want.cost))) and r.num_checked == 1
    np.testing.assert_array_equal(r.trajectory, np.asarray(want.trajectories[r.index], np.float64))
    assert not np.array_equal(np.asarray(want.trajectories), first.candidates)
    assert set(r.timings) == {"ik", "chain", "check", "retry", "total"} and r.timings["retry"] > 0
    assert "retry 1 of 2, at 0.25 w" in r.message
    # none passes anywhere: every factor is tried and the first attempt's plan comes back, success False
    p._checker_factory = _NeverValid
    r = p.plan(spec, key)
    here._checker_factory = _NeverValid
    try:
        plain = here.plan(spec, key)
    finally:
        here._checker_factory = None
    assert not r.success and r.attempts == 3 and r.w_factor == 1.0
    assert (r.index, r.num_checked) == (plain.index, plain.num_checked)
    np.testing.assert_array_equal(r.trajectory, plain.trajectory)
    assert "2 retries (at 0.25, 2 w) found none either" in r.message
    assert r.timings["total"] == pytest.approx(r.timings["ik"] + r.timings["chain"] + r.timings["check"] + r.timings["retry"])
    # a first attempt that passes runs no retry: its lowest-J candidate, as the plain plan's chain
    p._checker_factory = type("_AllValid", (_FailFirst,), {"n": 0})
    try:
        r = p.plan(spec, key)
    finally:
        p._checker_factory = None
    assert r.success and r.attempts == 1 and r.w_factor == 1.0 and "retry" not in r.timings
    assert r.index == int(np.argmin(first.costs)) and r.num_checked == 1
    np.testing.assert_array_equal(r.candidates, first.candidates)


def test_plan_batch_retries_its_failed_members_on_their_own_chain_keys(plan_and_planner):
    here = plan_and_planner[0]
    p = here.with_host(retry_w=(0.5,))
    p._checker_factory = _FailFirst
    specs = [_spec(0.45, 0.6), _spec(0.35, -0.5)]
    key = jax.random.PRNGKey(7)
    got = p.plan_batch(specs, key)
    _, chain_keys = p._batch_keys(key, 2)
    for spec, r, kc in zip(specs, got, chain_keys):
        want = _lone_chain(p, spec, jax.random.fold_in(kc, 1), 0.5 * 0.5)
        assert r.success and r.attempts == 2 and r.w_factor == 0.5
        assert r.index == int(np.argmin(np.asarray(want.cost)))
        np.testing.assert_allclose(r.trajectory, np.asarray(want.trajectories[r.index], np.float64), atol=1e-6)
        assert r.timings["retry"] > 0


def test_retry_w_validation_and_its_option():
    from socdiff_jax.commands import plan as plan_cmd
    from socdiff_jax.evaluate import _plan_fields

    assert planner.PlannerConfig(retry_w=(0.25, 1)).retry_w == (0.25, 1)
    for bad in ((0.0,), (-1.0,), (float("nan"),), (True,), [0.25], 0.25, ("0.25",)):
        with pytest.raises(ValueError, match="retry_w"):
            planner.PlannerConfig(retry_w=bad)
    assert plan_cmd.retry_factors("0.25,0.5") == (0.25, 0.5)
    assert plan_cmd.retry_factors("") == () == plan_cmd.retry_factors("none")
    import argparse

    for bad in ("x", "0", "-1", "0.25,", "inf"):
        with pytest.raises(argparse.ArgumentTypeError, match="retry-w"):
            plan_cmd.retry_factors(bad)
    # evaluate's records keep the attempts and the returned attempt's factor (1 and 1.0 for a plain plan)
    rec = _plan_fields(type("R", (), {"success": True, "attempts": 2, "w_factor": 0.25})())
    assert (rec["attempts"], rec["w_factor"]) == (2, 0.25)
    rec = _plan_fields(type("R", (), {"success": True})())
    assert (rec["attempts"], rec["w_factor"]) == (1, 1.0)
    # and the summaries count the problems planned twice and those a retry solved (over records that carry it)
    from socdiff_jax.evaluate import aggregate

    agg = aggregate([{"error": None, "attempts": 2, "planner_success": True},
                     {"error": None, "attempts": 1, "planner_success": True},
                     {"error": None, "attempts": 3, "planner_success": False}, {"error": None}])
    assert agg["retried_pct"] == pytest.approx(200 / 3) and agg["solved_by_retry_pct"] == pytest.approx(100 / 3)
    assert aggregate([{"error": None}])["retried_pct"] is None


def test_retry_steps_respace_the_retries_chain(tiny_model, plan_and_planner):
    here, spec, _ = plan_and_planner
    p = here.with_host(retry_w=(1.0,), retry_steps=4)  # T = 8: the retries on 4 respaced steps
    p._checker_factory = _FailFirst
    traces = p.trace_count
    key = jax.random.PRNGKey(3)
    r = p.plan(spec, key)
    assert p.trace_count == traces + 1  # the respaced chain is its own program
    gcfg = guidance.with_traced_start(here.cfg.guidance.with_sample_steps(4, T))
    want = p._chain_jit(p.model.params, jnp.asarray(spec.start, jnp.float32), jnp.asarray(spec.goal_q, jnp.float32),
                        p.obstacles(io.to_problem(spec).scene), jax.random.fold_in(jax.random.split(key)[1], 1), gcfg)
    assert r.success and r.attempts == 2 and r.index == int(np.argmin(np.asarray(want.cost)))
    np.testing.assert_array_equal(r.trajectory, np.asarray(want.trajectories[r.index], np.float64))
    assert r.u_curve.shape == (4,) and "4 steps" in r.message
    for bad in (1, -2, True, 2.0):
        with pytest.raises(ValueError, match="retry_steps"):
            planner.PlannerConfig(retry_w=(1.0,), retry_steps=bad)
    with pytest.raises(ValueError, match="needs retry_w"):
        planner.PlannerConfig(retry_steps=4)
    with pytest.raises(ValueError, match="already respaced"):
        planner.PlannerConfig(guidance=guidance.GuidanceConfig(sample_steps=32), retry_w=(1.0,), retry_steps=8)
    with pytest.raises(ValueError, match="exceeds the model's T"):
        planner.Planner(cfg=dataclasses.replace(_cfg(), retry_w=(1.0,), retry_steps=T + 1), model=tiny_model)


def test_retry_options_of_the_commands():
    import argparse

    from socdiff_jax import cli
    from socdiff_jax.commands import plan as plan_cmd

    ap = argparse.ArgumentParser()
    plan_cmd.add_retry_argument(ap)
    args = ap.parse_args(["--retry-w", "0.25,1", "--retry-steps", "32"])
    pcfg = plan_cmd.with_retry(planner.PlannerConfig(), args, cli)
    assert (pcfg.retry_w, pcfg.retry_steps) == ((0.25, 1.0), 32)
    assert plan_cmd.with_retry(planner.PlannerConfig(), ap.parse_args([]), cli) == planner.PlannerConfig()
    with pytest.raises(cli.InputError, match="--retry-steps needs --retry-w"):
        plan_cmd.with_retry(planner.PlannerConfig(), ap.parse_args(["--retry-steps", "32"]), cli)
    with pytest.raises(cli.InputError, match="--retry-steps"):
        plan_cmd.with_retry(planner.PlannerConfig(), ap.parse_args(["--retry-w", "1", "--retry-steps", "1"]), cli)
    with pytest.raises(SystemExit):
        ap.parse_args(["--retry-w", "0"])


def test_a_bad_model_with_retry_steps_is_named_as_the_model_not_the_option(tmp_path, capsys):
    # CheckpointError is a ValueError too: the commands' --retry-steps relabelling must let it through as it is
    from socdiff_jax import cli

    bad = tmp_path / "model"
    bad.mkdir()
    (bad / "config.json").write_text('{"format": ')  # torn
    problem = os.path.join(os.path.dirname(__file__), "..", "examples", "cubby_task_oriented.json")
    code = cli.main(["plan", problem, "--out", str(tmp_path / "p.json"), "--model", str(bad), "--retry-w", "1",
                     "--retry-steps", "8", "--quiet"])
    err = capsys.readouterr().err
    assert code == cli.EXIT_BAD_INPUT and "--retry-steps" not in err and "config.json" in err


def test_w_split_batch_members_are_the_unsplit_chains_halves(tiny_model):
    """`GuidanceConfig.w_split` through the planner's batch chain (evaluate's path): each member's candidates
    k < K / 2 are the batch chain's at w and the rest its chain's at w x w_split (same keys), so a split folder's
    halves can be read against unsplit runs of the same keys (session 40, experiments/results/wsplit_*)."""
    specs = [_spec(0.45, 0.6), _spec(0.5, -0.5)]
    key = jax.random.PRNGKey(5)

    def cands(**kw):
        p = planner.Planner(cfg=_cfg(start=3, **kw), model=tiny_model)  # guided from step 3: the scales matter
        return [r.candidates for r in p.plan_batch(specs, key)]

    split, hi, lo = cands(w=0.5, w_split=0.25), cands(w=0.5), cands(w=0.125)
    h = K // 2
    for s, a, b in zip(split, hi, lo):
        np.testing.assert_allclose(s[:h], a[:h], atol=1e-5)
        np.testing.assert_allclose(s[h:], b[h:], atol=1e-5)
        assert np.abs(s[h:] - a[h:]).max() > 1e-3  # the second half really is guided at the other scale
