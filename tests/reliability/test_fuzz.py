"""Hypothesis fuzzing of problem parsing, costs, the sampler and the check.

Two profiles per target: a short one for CI (about a second or two each once compiled) and
a `slow` long one; the long ones total LONG_TOTAL = 10,000 cases (io 5,000, costs 3,000,
sampler 1,000, check 1,000), beyond tests/test_costs.py's own 1,000-case cost fuzz.

Properties (each against something the code under test does not compute):
- io: any mutation of a valid problem either parses into finite float32-safe arrays with unit
  quaternions and joint values within the limits, which round-trip exactly, or raises InputError
  naming the file; never another exception.
- costs: finite, non-negative J and finite gradients for boxes from 1e-30 to 1e30 m and any
  float32 joint values; exactly 0 (with a 0 gradient) when every box is masked out.
- sampler: finite trajectories whose endpoints equal start and goal exactly, U in [1, K], the
  start step in [0, T], for any endpoints, scale w, temperature lam and key.
- check: the sphere model (numba, an independent engine) is conservative against the MuJoCo
  meshes; the report's position error equals numpy FK's; success_mpinets implies success_paper.
"""
from __future__ import annotations

import copy
import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from socdiff_jax import costs, diffusion, guidance
from socdiff_jax.cli import InputError
from socdiff_jax.robot import geometry, kinematics, panda

from .conftest import EXAMPLE

LONG = {"io": 5000, "costs": 3000, "sampler": 1000, "check": 1000}
LONG_TOTAL = sum(LONG.values())
assert LONG_TOTAL >= 10_000


def _ci(n):
    return settings(max_examples=n, deadline=None, derandomize=True, database=None,
                    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])


def _long(n):
    return settings(max_examples=n, deadline=None, database=None,
                    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])


# ----------------------------------------------------------------------------- io

_BASE = json.loads(EXAMPLE.read_text())
F32_MAX = float(np.finfo(np.float32).max)


def _paths(node, prefix=()):
    """Every (path) to a value inside the problem dict, containers included."""
    out = [prefix] if prefix else []
    if isinstance(node, dict):
        for k, v in node.items():
            out += _paths(v, prefix + (k,))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            out += _paths(v, prefix + (i,))
    return out


_PATHS = _paths(_BASE)
_floats = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -0.0, 1.0, -1.0, 1e-320, 1e300, -1e300, 3.5e38, 2.8973, -3.0718, 0.999, 1.001]),
)
_json = st.recursive(
    st.one_of(st.none(), st.booleans(), st.integers(-10**20, 10**20), _floats, st.text(max_size=6)),
    lambda inner: st.one_of(st.lists(inner, max_size=8), st.dictionaries(st.text(max_size=6), inner, max_size=4)),
    max_leaves=12,
)
_mutation = st.tuples(st.sampled_from(_PATHS), st.one_of(st.just("DELETE"), _json,
                                                         st.lists(_floats, min_size=1, max_size=8)))


def _apply(d, path, value):
    node = d
    for k in path[:-1]:
        node = node[k]
    if value == "DELETE":
        if isinstance(node, dict):
            del node[path[-1]]
        else:
            node.pop(path[-1])
    else:
        node[path[-1]] = value


def _check_io(mutations):
    from socdiff_jax.scene import io

    d = copy.deepcopy(_BASE)
    for path, value in mutations:
        try:
            _apply(d, path, value)
        except (KeyError, IndexError, TypeError):
            pass  # an earlier mutation removed or replaced the parent
    try:
        spec = io.spec_from_dict(d, "fuzz.json")
    except InputError as exc:
        assert "fuzz.json" in str(exc)
        event("refused with InputError")
        return False
    event("accepted")
    arrays = [spec.start, spec.goal_position, spec.goal_quat_wxyz, spec.cuboid_centers, spec.cuboid_dims,
              spec.cuboid_quats, spec.cylinder_centers, spec.cylinder_radii, spec.cylinder_heights,
              spec.cylinder_quats, spec.target_volume.center, spec.target_volume.dims]
    for a in arrays:
        a = np.asarray(a, np.float64)
        assert np.all(np.isfinite(a)) and (a.size == 0 or np.max(np.abs(a)) <= F32_MAX)
    for q in [spec.goal_quat_wxyz, spec.target_volume.quat_wxyz, *spec.cuboid_quats, *spec.cylinder_quats]:
        assert abs(np.linalg.norm(q) - 1.0) < 1e-9
    tol = panda.JOINT_LIMIT_TOLERANCE
    for q in [spec.start] + ([spec.goal_q] if spec.goal_q is not None else []):
        assert np.all(q >= panda.JOINT_LIMITS[:, 0] - tol) and np.all(q <= panda.JOINT_LIMITS[:, 1] + tol)
    assert np.all(spec.cuboid_dims >= 0) and np.all(spec.cylinder_radii >= 0)
    again = io.spec_from_dict(json.loads(json.dumps(io.spec_to_dict(spec))), "round-trip")
    np.testing.assert_array_equal(again.start, spec.start)
    np.testing.assert_array_equal(again.cuboid_centers, spec.cuboid_centers)
    np.testing.assert_array_equal(again.goal_quat_wxyz, spec.goal_quat_wxyz)
    return True


@_ci(150)
@given(st.lists(_mutation, min_size=1, max_size=3))
def test_fuzz_problem_parsing(mutations):
    _check_io(mutations)


@pytest.mark.slow
@_long(LONG["io"])
@given(st.lists(_mutation, min_size=1, max_size=3))
def test_fuzz_problem_parsing_long(mutations):
    _check_io(mutations)


# ----------------------------------------------------------------------------- costs

B_FUZZ, H_FUZZ = 4, 8


@pytest.fixture(scope="module")
def robot32():
    robot = kinematics.load_robot(jnp.float32)
    return robot, geometry.link_boxes(robot)


_value_grad = jax.jit(costs.value_and_guidance_gradient, static_argnames=("cfg",))
_CFGS = (costs.CostConfig.paper_default(), costs.CostConfig.edmp())


@st.composite
def _cost_case(draw):
    scale = draw(st.sampled_from([1e-30, 1e-6, 0.01, 0.3, 1.0, 10.0, 1e6, 1e30]))
    c = np.array(draw(st.lists(st.floats(-1.0, 1.0), min_size=B_FUZZ * 3, max_size=B_FUZZ * 3))).reshape(B_FUZZ, 3)
    c = c * draw(st.sampled_from([0.5, 1.0, 1e3, 1e30])) + np.array([0.3, 0.0, 0.4])
    d = np.array(draw(st.lists(st.floats(0.0, 2.0), min_size=B_FUZZ * 3, max_size=B_FUZZ * 3))).reshape(B_FUZZ, 3)
    d = d * scale
    mask = np.array(draw(st.lists(st.booleans(), min_size=B_FUZZ, max_size=B_FUZZ)))
    q_scale = draw(st.sampled_from([0.1, 1.0, 3.0, 100.0, 1e6, 1e30]))
    q = np.array(draw(st.lists(st.floats(-1.0, 1.0), min_size=H_FUZZ * 7, max_size=H_FUZZ * 7))).reshape(H_FUZZ, 7)
    q = panda.NEUTRAL + q * q_scale
    t = draw(st.integers(0, 256))
    cfg = draw(st.sampled_from(_CFGS))
    lo, hi = (c - d / 2).astype(np.float32), (c + d / 2).astype(np.float32)
    return q.astype(np.float32), lo, hi, mask, t, cfg


def _check_costs(robot32, case):
    robot, boxes = robot32
    q, lo, hi, mask, t, cfg = case
    obs = costs.ObstacleBoxes(lo=jnp.asarray(lo), hi=jnp.asarray(hi), mask=jnp.asarray(mask))
    J, g = _value_grad(jnp.asarray(q), obs, t, cfg, robot, boxes)
    J, g = float(J), np.asarray(g)
    assert math.isfinite(J) and J >= 0.0 and np.all(np.isfinite(g)), (J, t)
    if not mask.any():
        assert J == 0.0 and not np.any(g)


@_ci(25)
@given(case=_cost_case())
def test_fuzz_costs(robot32, case):
    _check_costs(robot32, case)


@pytest.mark.slow
@_long(LONG["costs"])
@given(case=_cost_case())
def test_fuzz_costs_long(robot32, case):
    _check_costs(robot32, case)


# ----------------------------------------------------------------------------- sampler

K_FUZZ, T_FUZZ = 4, 8
_SCHEDULE = diffusion.make_schedule(T=T_FUZZ, kind="scaled_linear")


def _eps(x, t):
    # a smooth stand-in denoiser: shrinks x and adds a t-dependent wobble (keeps shapes, no NaN source)
    return 0.3 * x + 0.05 * jnp.sin(x * t[:, None, None])


def _cost(q, t):
    # a bowl plus a wall: zero, smooth and non-zero regions all occur
    return jnp.sum(q ** 2) * 1e-2 + jnp.sum(jnp.maximum(q[:, 0] - 0.5, 0.0) ** 2)


@jax.jit
def _run_chain(start, goal, key, w, lam):
    cfg = guidance.GuidanceConfig(K=K_FUZZ, w=w, lam=lam, start="dynamic", min_start_step=2, grad_clip=10.0)
    return guidance.sample_chain(_eps, _cost, _SCHEDULE, start, goal, key, cfg, H=H_FUZZ)


@st.composite
def _chain_case(draw):
    ends = np.array(draw(st.lists(st.floats(-1.0, 1.0, width=32), min_size=14, max_size=14)), np.float32)
    w = draw(st.sampled_from([0.0, 1e-6, 0.1, 1.0, 100.0]))
    lam = draw(st.sampled_from([1e-6, 1e-3, 0.1, 10.0, 1e6]))
    seed = draw(st.integers(0, 2**31 - 1))
    return ends[:7], ends[7:], seed, w, lam


def _check_chain(case):
    start, goal, seed, w, lam = case
    r = _run_chain(jnp.asarray(start), jnp.asarray(goal), jax.random.PRNGKey(seed), jnp.float32(w), jnp.float32(lam))
    x = np.asarray(r.trajectories)
    assert x.shape == (K_FUZZ, H_FUZZ, 7) and np.all(np.isfinite(x)), (w, lam)
    np.testing.assert_array_equal(x[:, 0], np.broadcast_to(start, (K_FUZZ, 7)))
    np.testing.assert_array_equal(x[:, -1], np.broadcast_to(goal, (K_FUZZ, 7)))
    u = np.asarray(r.u_curve)
    assert np.all(np.isfinite(u)) and np.all(u >= 1.0 - 1e-4) and np.all(u <= K_FUZZ + 1e-3)
    assert 0 <= int(r.start_step) <= T_FUZZ and np.all(np.isfinite(np.asarray(r.cost)))


@_ci(15)
@given(case=_chain_case())
def test_fuzz_sampler(case):
    _check_chain(case)


@pytest.mark.slow
@_long(LONG["sampler"])
@given(case=_chain_case())
def test_fuzz_sampler_long(case):
    _check_chain(case)


# ----------------------------------------------------------------------------- check


@st.composite
def _check_case(draw):
    n = draw(st.integers(0, 3))
    boxes = []
    for _ in range(n):
        c = draw(st.tuples(st.floats(0.1, 0.8), st.floats(-0.5, 0.5), st.floats(0.0, 0.9)))
        d = draw(st.tuples(*[st.sampled_from([0.0, 0.02, 0.1, 0.3])] * 3))
        boxes.append((c, d))
    H = draw(st.integers(1, 4))
    lo, hi = panda.JOINT_LIMITS[:, 0], panda.JOINT_LIMITS[:, 1]
    u = np.array(draw(st.lists(st.floats(-0.05, 1.05), min_size=H * 7, max_size=H * 7))).reshape(H, 7)
    return boxes, lo + u * (hi - lo)


def _check_check(case):
    from socdiff_jax.check import MeshChecker, SphereChecker, check_problem
    from socdiff_jax.scene import io

    boxes, w = case
    pos, quat = io.right_gripper_pose(panda.NEUTRAL)
    spec = io.ProblemSpec(
        scene_type="tabletop", problem_type="neutral_start", start=panda.NEUTRAL.copy(), goal_position=pos,
        goal_quat_wxyz=quat, goal_q=None, target_volume=io.default_target_volume(pos, quat),
        cuboid_centers=np.array([b[0] for b in boxes], float).reshape(-1, 3),
        cuboid_dims=np.array([b[1] for b in boxes], float).reshape(-1, 3),
        cuboid_quats=np.tile([1.0, 0, 0, 0], (len(boxes), 1)))
    scene = io.scene_from_spec(spec)
    mesh = MeshChecker(scene)
    m = mesh.config_report(w)
    s = SphereChecker(scene).config_report(w)
    assert not np.any(s["env_free"] & ~m["env_free"])  # spheres cover the meshes
    assert np.array_equal(s["within_limits"], m["within_limits"])
    rep = check_problem(spec, w, checker=mesh, resolution_rad=0.2)
    p = io.forward_kinematics_np(w[-1:])[0, panda.FRAME_INDEX["right_gripper"], :3, 3]
    assert abs(rep["position_error_m"] - float(np.linalg.norm(p - pos))) < 1e-4
    assert not rep["success_mpinets"] or rep["success_paper"]
    assert rep["collision_free"] <= bool(np.all(m["env_free"]))  # a waypoint hit is a trajectory hit
    if rep["first_collision"] is not None:
        assert 0 <= rep["first_collision"]["position"] <= len(w) - 1


@_ci(10)
@given(case=_check_case())
def test_fuzz_check(case):
    _check_check(case)


@pytest.mark.slow
@_long(LONG["check"])
@given(case=_check_case())
def test_fuzz_check_long(case):
    _check_check(case)
