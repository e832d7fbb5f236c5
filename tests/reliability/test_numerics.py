"""Numerics: no NaN from zero gradients, degenerate boxes or float32 extremes; the NaN guard.

References: numpy float64 for the softmax uniformity and box overlaps, the unguided chain
for a zero-gradient guided one (they must agree bit for bit), exit code 4 and no file
for a planner that returns NaN.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from socdiff_jax import cli, costs, diffusion, guidance
from socdiff_jax.robot import geometry, kinematics, panda

from .conftest import TINY_H, run_cli, write_json

F32_MAX = float(np.finfo(np.float32).max)


@pytest.fixture(scope="module")
def robot32():
    robot = kinematics.load_robot(jnp.float32)
    return robot, geometry.link_boxes(robot)


_value_grad = jax.jit(costs.value_and_guidance_gradient, static_argnames=("cfg",))


def _obs(lo, hi, mask=None):
    lo, hi = np.asarray(lo, np.float32).reshape(-1, 3), np.asarray(hi, np.float32).reshape(-1, 3)
    mask = np.ones(len(lo), bool) if mask is None else np.asarray(mask, bool)
    return costs.ObstacleBoxes(lo=jnp.asarray(lo), hi=jnp.asarray(hi), mask=jnp.asarray(mask))


def _traj(H=TINY_H):
    s = np.linspace(0, 1, H)[:, None]
    goal = panda.NEUTRAL.copy()
    goal[0] += 0.8
    return jnp.asarray(panda.NEUTRAL + s * (goal - panda.NEUTRAL), jnp.float32)


# ----------------------------------------------------------------------------- costs at the extremes

EXTREME_SCENES = {
    # a box holding the whole workspace: every robot box overlaps fully (largest finite J)
    "everything_inside": ([-1e3] * 3, [1e3] * 3),
    # a box as large as float32 allows around the robot: hi - lo is at F32_MAX, not inf
    "float32_max_box": ([-F32_MAX / 2] * 3, [F32_MAX / 2] * 3),
    "far_away": ([1e30] * 3, [1e30 + 1e24] * 3),
    "far_negative": ([-3e38] * 3, [-2e38] * 3),
    "zero_volume": ([0.3, 0.0, 0.3], [0.3, 0.0, 0.3]),
    "denormal_sides": ([0.4, 0.0, 0.4], [0.4 + 1e-45, 1e-45, 0.4 + 1e-45]),
    "inverted": ([0.6, 0.2, 0.6], [0.2, -0.2, 0.2]),  # hi < lo: no volume, never negative
    "flat_plane_through_robot": ([-1.0, -1.0, 0.3], [1.0, 1.0, 0.3]),
}


@pytest.mark.parametrize("name", sorted(EXTREME_SCENES))
@pytest.mark.parametrize("cfg_name", ["paper", pytest.param("edmp", marks=pytest.mark.slow)])
def test_costs_finite_at_float32_extremes(robot32, name, cfg_name):
    robot, boxes = robot32
    cfg = costs.CostConfig.paper_default() if cfg_name == "paper" else costs.CostConfig.edmp()
    lo, hi = EXTREME_SCENES[name]
    obs = _obs([lo, [0, 0, 0]], [hi, [0, 0, 0]], [True, False])
    for t in (0, 1, 128, 256):
        J, g = _value_grad(_traj(), obs, t, cfg, robot, boxes)
        J, g = float(J), np.asarray(g)
        assert np.isfinite(J) and J >= 0 and np.all(np.isfinite(g)), (name, t, J)
        if name.startswith("far"):  # beyond any clearance: exactly zero, gradient too
            assert J == 0.0 and not np.any(g), (name, t, J)


def test_overlap_volume_matches_numpy_at_extremes():
    """costs.overlap_volume against float64 numpy for boxes from denormal to float32-max sides."""
    rng = np.random.default_rng(0)
    scales = np.array([1e-40, 1e-20, 1e-3, 1.0, 1e3, 1e12])
    for _ in range(300):
        s = rng.choice(scales)
        a_lo = rng.uniform(-1, 1, 3) * s
        a_hi = a_lo + rng.uniform(0, 2, 3) * s
        b_lo = rng.uniform(-1, 1, 3) * s
        b_hi = b_lo + rng.uniform(0, 2, 3) * s
        f32 = lambda x: jnp.asarray(np.float32(x))
        got = float(costs.overlap_volume(f32(a_lo), f32(a_hi), f32(b_lo), f32(b_hi)))
        lo, hi = np.maximum(np.float32(a_lo), np.float32(b_lo)), np.minimum(np.float32(a_hi), np.float32(b_hi))
        want = float(np.prod(np.clip(hi.astype(np.float64) - lo.astype(np.float64), 0, None)))
        assert np.isfinite(got) and got >= 0
        if want > 1e-30 and want < 1e30:
            np.testing.assert_allclose(got, want, rtol=1e-5)
        elif want == 0.0:
            assert got == 0.0


def test_costs_of_wild_joint_angles_are_finite(robot32):
    """An untrained model's hundreds of radians (and the float32 extreme) give finite J and gradient."""
    robot, boxes = robot32
    obs = _obs([[0.3, -0.3, 0.2], [0, 0, 0]], [[0.6, 0.3, 0.5], [0, 0, 0]], [True, False])  # shape as above
    for scale in (1e2, 1e4, 1e8, 1e30):
        traj = jnp.asarray(np.random.default_rng(1).uniform(-1, 1, (TINY_H, 7)) * scale, jnp.float32)
        J, g = _value_grad(traj, obs, 1, costs.CostConfig.paper_default(), robot, boxes)
        assert np.isfinite(float(J)) and np.all(np.isfinite(np.asarray(g))), scale


def test_io_refuses_values_beyond_float32(tmp_path, problem_dict, trajectory_file):
    """1e300 is finite in JSON/float64 but inf in the float32 scene: refused at the file."""
    problem_dict["obstacles"]["cuboids"][0]["center"] = [1e300, 0.0, 0.0]
    f = write_json(tmp_path / "p.json", problem_dict)
    rc, _, err = run_cli(["check", f, trajectory_file])
    assert rc == cli.EXIT_BAD_INPUT and "'obstacles.cuboids[0].center'" in err and "float32" in err, err


# ----------------------------------------------------------------------------- the detector's softmax


def _np_uniformity(J, lam):
    J = np.asarray(J, np.float64)
    ok = np.isfinite(J)
    if not ok.any():
        return float(len(J))
    a = np.where(ok, -J / lam, -np.inf)
    a = a - a[ok].max()
    w = np.exp(a) / np.exp(a).sum()
    return 1.0 / np.sum(w ** 2)


@pytest.mark.parametrize("J, lam", [
    ([0.0, 0.0, 0.0, 0.0], 0.1),
    ([1e-30, 0.0, 5e-31, 0.0], 1e-30),
    ([1e38, 3e38, 2e38, 0.0], 0.1),
    ([3e38, 3e38, 3e38, 3e38], 1e-3),
    ([1.0, np.inf, 2.0, np.nan], 0.1),
    ([np.nan, np.nan, np.nan, np.nan], 0.1),
    ([np.inf, -np.inf, 0.0, 1.0], 0.1),
    ([1e-3, 2e-3, 3e-3, 4e-3], 1e3),
])
def test_uniformity_matches_numpy_and_stays_finite(J, lam):
    got = float(guidance.uniformity(jnp.asarray(J, jnp.float32), lam))
    assert np.isfinite(got) and 1.0 - 1e-5 <= got <= len(J) + 1e-4, got
    if not any(np.isneginf(J)):
        np.testing.assert_allclose(got, _np_uniformity(np.asarray(J, np.float32), lam), rtol=1e-4)


# ----------------------------------------------------------------------------- the chain


def _linear_eps(x, t):
    return 0.1 * x


def _schedule():
    return diffusion.make_schedule(T=8, kind="scaled_linear")


def _chain(cost_fn, key, **kw):
    cfg = guidance.GuidanceConfig(K=4, **kw)
    start, goal = jnp.zeros(7, jnp.float32), jnp.full(7, 0.5, jnp.float32)
    return guidance.sample_chain(_linear_eps, cost_fn, _schedule(), start, goal, key, cfg, H=TINY_H)


def test_zero_gradient_guidance_equals_no_guidance_bit_for_bit():
    """A flat cost: the guided chain (w = 0.5, clipped gradient) is exactly the unguided one."""
    flat = lambda q, t: 0.0 * jnp.sum(q)
    key = jax.random.PRNGKey(4)
    guided = jax.jit(lambda k: _chain(flat, k, start=8, w=0.5, grad_clip=1.0))(key)
    plain = jax.jit(lambda k: _chain(flat, k, start="off"))(key)
    assert np.all(np.isfinite(np.asarray(guided.trajectories)))
    np.testing.assert_array_equal(np.asarray(guided.trajectories), np.asarray(plain.trajectories))


def test_one_nan_sample_does_not_poison_the_others():
    """A cost that is NaN for one of the K samples: the other K-1 stay finite, the detector stays finite."""
    def cost(q, t):
        return jnp.sum(q ** 2)  # NaN for the poisoned sample only

    def eps(x, t):
        poison = jnp.zeros_like(x).at[0, 1:-1].set(jnp.nan)  # sample 0 goes NaN in its interior
        return 0.1 * x + poison

    cfg = guidance.GuidanceConfig(K=4, start="dynamic", min_start_step=4)
    start, goal = jnp.zeros(7, jnp.float32), jnp.full(7, 0.5, jnp.float32)
    r = jax.jit(lambda k: guidance.sample_chain(eps, cost, _schedule(), start, goal, k, cfg, H=TINY_H))(
        jax.random.PRNGKey(0))
    traj = np.asarray(r.trajectories)
    assert not np.all(np.isfinite(traj[0]))  # the poisoned one is NaN ...
    assert np.all(np.isfinite(traj[1:]))  # ... the others are not
    assert np.all(np.isfinite(np.asarray(r.u_curve))) and np.all(np.isfinite(np.asarray(r.u_ema_curve)))
    assert 0 <= int(r.start_step) <= 8


# ----------------------------------------------------------------------------- the guard (exit 4)


def test_plan_guard_reports_nan_instead_of_writing_it(tmp_path, problem_dict, tiny_model_dir, monkeypatch):
    """A planner returning a NaN trajectory: exit 4, a message, and no trajectory file."""
    from socdiff_jax import planner

    def nan_plan(self, spec, key):
        return planner.PlanResult(
            trajectory=np.full((TINY_H, 7), np.nan), index=0, costs=np.full(4, np.nan), start_step=0,
            u_curve=np.zeros(8), u_ema_curve=np.zeros(8), success=False, num_checked=0, goal_q=spec.goal_q,
            goal_from_ik=False, ik_ok=True, timings={"total": 0.0}, message="nan")

    monkeypatch.setattr(planner.Planner, "plan", nan_plan)
    f = write_json(tmp_path / "p.json", problem_dict)
    out = tmp_path / "plan.json"
    rc, o, e = run_cli(["plan", f, "--out", out, "--model", tiny_model_dir, "--k", 4])
    assert rc == cli.EXIT_NUMERICAL and "numerical failure" in e and "Traceback" not in e, (rc, o, e)
    assert not out.exists()


@pytest.mark.slow  # compiles the real chain (~30 s on 2 loaded cores)
def test_plan_guard_with_an_overflowing_model(tmp_path, problem_dict, tiny_model_dir):
    """Finite but huge weights (1e30) overflow the real chain to inf/NaN: the guard gives exit 4."""
    import shutil

    d = tmp_path / "model"
    shutil.copytree(tiny_model_dir, d)
    with np.load(d / "params.npz") as z:
        flat = {k: (z[k] * np.float32(1e30)) if "kernel" in k else z[k] for k in z.files}
    with open(d / "params.npz", "wb") as fh:
        np.savez(fh, **flat)
    f = write_json(tmp_path / "p.json", problem_dict)
    out = tmp_path / "plan.json"
    rc, o, e = run_cli(["plan", f, "--out", out, "--model", d, "--k", 4])
    assert rc == cli.EXIT_NUMERICAL and "numerical failure" in e, (rc, o, e)
    assert not out.exists()


@pytest.mark.slow  # compiles a train step (~25 s on 2 loaded cores)
def test_train_guard_stops_on_a_non_finite_loss(tmp_path):
    """lr = 1e30 blows the weights up: `socdiff train` stops with exit 4 at the first logged step."""
    import json

    from . import _jobs

    data = tmp_path / "data.npy"
    np.save(data, _jobs.train_data())
    out = tmp_path / "run"
    rc, o, e = run_cli(["train", "--data", data, "--out", out, "--steps", 20, "--batch", 8, "--dims", "8",
                        "--T", 4, "--optimizer", "sgd", "--lr", 1e30, "--grad-clip", 0, "--ema", 0,
                        "--log-every", 5, "--ckpt-every", 5, "--quiet"])
    assert rc == cli.EXIT_NUMERICAL and "non-finite loss" in o, (rc, o, e)
    recs = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert not np.isfinite(recs[-1]["loss"])  # the failing window is on record
