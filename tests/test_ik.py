"""Batched IK: solves FK poses of random valid configurations; checked by independent FK in numpy."""
from __future__ import annotations

import functools
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from socdiff_jax.robot import ik, panda
from socdiff_jax.robot.kinematics import forward_kinematics, load_robot

LO, HI = panda.JOINT_LIMITS[:, 0], panda.JOINT_LIMITS[:, 1]


@functools.lru_cache(maxsize=1)
def _gripper_fk():
    """Jitted batched FK of right_gripper, built once (a fresh lambda would recompile per call)."""
    robot = load_robot()
    return jax.jit(jax.vmap(lambda q: forward_kinematics(robot, q)[-1]))


def _targets(n, seed):
    """FK poses (right_gripper) of n random configurations within the limits."""
    qs = np.random.default_rng(seed).uniform(LO, HI, size=(n, 7)).astype(np.float32)
    Ts = np.asarray(_gripper_fk()(jnp.asarray(qs)))
    return qs, Ts


def _check_errors(q, T_target):
    """Independent error of q against T_target: numpy float64 FK from the same tables."""
    T = np.asarray(_gripper_fk()(jnp.asarray(q)), np.float64)
    pos = np.linalg.norm(T[:, :3, 3] - T_target[:3, 3], axis=-1)
    cos = (np.einsum("sij,ij->s", T[:, :3, :3], T_target[:3, :3]) - 1) / 2
    rot = np.arccos(np.clip(cos, -1, 1))
    return pos, rot


def _solve_many(Ts, seed):
    robot = load_robot()
    results, times = [], []
    for i, T in enumerate(Ts):
        t = time.perf_counter()
        res = ik.solve_ik_jit(robot, jnp.asarray(T), jax.random.key(seed + i))
        jax.block_until_ready(res)
        times.append(time.perf_counter() - t)
        results.append(jax.tree.map(np.asarray, res))
    return results, times


def _assert_solved(qs, Ts, results, min_rate=0.99):
    solved = 0
    for T, res in zip(Ts, results):
        assert res.q.shape == (64, 7)
        assert np.all(res.q >= LO - 1e-6) and np.all(res.q <= HI + 1e-6)  # every seed, not only the best
        pos, rot = _check_errors(res.q[:1], T)
        if res.success[0]:
            # The solver's own claim must hold under an independent check (small float32 slack).
            assert pos[0] <= 1e-3 + 1e-5 and rot[0] <= np.deg2rad(1.0) + 1e-4, (pos, rot)
            solved += 1
        else:
            assert not res.success.any()  # ranking: a success would be in row 0
    rate = solved / len(Ts)
    assert rate >= min_rate, rate
    return rate


def test_ik_solves_random_reachable_poses():
    qs, Ts = _targets(200, seed=0)
    ik.solve_ik_jit(load_robot(), jnp.asarray(Ts[0]), jax.random.key(0))  # compile outside timing
    results, times = _solve_many(Ts, seed=100)
    rate = _assert_solved(qs, Ts, results)
    print(f"IK: {rate:.3f} solved, median {1e3 * np.median(times):.1f} ms per pose (64 seeds)")


def test_ranking_and_distinct():
    robot = load_robot()
    _, Ts = _targets(3, seed=1)
    for T in Ts:
        res = jax.tree.map(np.asarray, ik.solve_ik_jit(robot, jnp.asarray(T), jax.random.key(3)))
        s, d = res.success, res.distinct
        assert np.all(d <= s)
        # Rows: distinct successes, then duplicate successes, then failures.
        group = np.where(d, 0, np.where(s, 1, 2))
        assert np.all(np.diff(group) >= 0), group
        assert d.sum() >= 2  # a random 7-DoF pose has several IK branches
        qd = res.q[d]
        gap = np.max(np.abs(qd[:, None] - qd[None]), axis=-1) + np.eye(len(qd))
        assert gap.min() >= 1e-2
        score = res.position_error / 1e-3 + res.rotation_error / np.deg2rad(1.0)
        assert np.all(np.diff(score[d]) >= -1e-6)
        # Every duplicate lies within the tolerance of some distinct solution.
        for q in res.q[s & ~d]:
            assert np.min(np.max(np.abs(qd - q), axis=-1)) < 1e-2
        # The reported errors agree with an independent check.
        pos, rot = _check_errors(res.q, T)
        np.testing.assert_allclose(res.position_error, pos, atol=2e-6)
        np.testing.assert_allclose(res.rotation_error, rot, atol=1e-3)


def test_q_init_seed_recovers_nearby_solution():
    robot = load_robot()
    qs, Ts = _targets(1, seed=2)
    q_true = qs[0]
    res = ik.solve_ik_jit(robot, jnp.asarray(Ts[0]), jax.random.key(0), q_init=jnp.asarray(q_true + 0.05))
    assert bool(res.success[0])
    dist = np.max(np.abs(np.asarray(res.q)[np.asarray(res.success)] - q_true), axis=-1)
    assert dist.min() < 1e-2  # the seeded run converges back to the generating configuration


def test_unreachable_target_fails_without_nan():
    robot = load_robot()
    T = np.eye(4, dtype=np.float32)
    T[:3, 3] = (2.0, 0.0, 0.5)  # 2 m away: beyond the Panda's ~0.86 m reach
    res = ik.solve_ik_jit(robot, jnp.asarray(T), jax.random.key(0))
    assert not bool(res.success.any())
    assert np.all(np.isfinite(np.asarray(res.q)))
    assert float(res.position_error.min()) > 0.9
    assert np.all(np.asarray(res.q) >= LO - 1e-6) and np.all(np.asarray(res.q) <= HI + 1e-6)


def test_rotation_log_matches_scipy():
    from scipy.spatial.transform import Rotation

    rv = np.random.default_rng(0).normal(size=(100, 3))
    rv *= (np.random.default_rng(1).uniform(0, np.pi - 1e-3, 100) / np.linalg.norm(rv, axis=-1))[:, None]
    R = Rotation.from_rotvec(rv).as_matrix()
    np.testing.assert_allclose(np.asarray(ik.rotation_log(jnp.asarray(R, jnp.float32))), rv, atol=2e-4)
    np.testing.assert_allclose(
        np.asarray(ik.rotation_angle(jnp.asarray(R, jnp.float32))), np.linalg.norm(rv, axis=-1), atol=1e-5
    )


@pytest.mark.slow
def test_ik_solves_1000_poses_slow():
    qs, Ts = _targets(1000, seed=10)
    ik.solve_ik_jit(load_robot(), jnp.asarray(Ts[0]), jax.random.key(0))
    results, times = _solve_many(Ts, seed=5000)
    rate = _assert_solved(qs, Ts, results)
    print(f"IK slow: {rate:.4f} solved of 1000, median {1e3 * np.median(times):.1f} ms per pose")


@pytest.mark.slow
def test_batch_and_other_frame_slow():
    robot = load_robot()
    qs, Ts = _targets(16, seed=20)
    res = ik.solve_ik_batch_jit(robot, jnp.asarray(Ts), jax.random.key(0), num_seeds=32)
    assert res.q.shape == (16, 32, 7)
    assert float(res.success[:, 0].mean()) >= 15 / 16
    T_hand = np.asarray(jax.vmap(lambda q: forward_kinematics(robot, q)[panda.FRAME_INDEX["panda_hand"]])(jnp.asarray(qs)))
    res = ik.solve_ik_jit(robot, jnp.asarray(T_hand[0]), jax.random.key(1), frame="panda_hand")
    assert bool(res.success[0])
