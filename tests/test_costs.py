"""Tests of socdiff_jax.costs against independent references.

References: numpy corner enumeration + scipy rotations for AABBs, explicit numpy loops
for box intersections, schedules re-typed from edmp_costs.md, Monte Carlo volumes,
central finite differences in float64.
"""
from __future__ import annotations

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from socdiff_jax import costs
from socdiff_jax.robot import geometry, kinematics, panda
from socdiff_jax.scene.types import Scene


def x64():
    """float64 context on jax 0.10 / 0.11 (jax.enable_x64) or older (jax.experimental)."""
    if hasattr(jax, "enable_x64"):
        return jax.enable_x64(True)
    from jax.experimental import enable_x64  # pragma: no cover

    return enable_x64()


# ----------------------------------------------------------------------------- references


def np_box_corners(center, dims, quat_wxyz):
    """(8, 3) corners of an oriented box, rotation from scipy (xyzw order)."""
    R = Rotation.from_quat(np.roll(np.asarray(quat_wxyz, float), -1)).as_matrix()
    signs = np.array(list(itertools.product([-0.5, 0.5], repeat=3)))
    return center + (signs * dims) @ R.T


def np_aabb(points):
    return points.min(0), points.max(0)


def np_overlap(alo, ahi, blo, bhi):
    v = 1.0
    for k in range(3):
        d = min(ahi[k], bhi[k]) - max(alo[k], blo[k])
        if d <= 0:
            return 0.0
        v *= d
    return v


def ref_time(t):
    return 1.0 + (t - 1.0) * 254.0 / 255.0


def ref_schedules(gid, tp):
    """(clearance, expansion) of EDMP guide `gid` at EDMP time tp, typed from edmp_costs.md."""
    A = 0.0 if tp <= 21 else min(0.4, 0.4 * (tp - 21) / (150 - 21))
    if tp < 21:
        B = 0.0
    else:
        B = min(0.4, 0.4 * 10 / 29 + (0.4 - 0.4 * 10 / 29) * (tp - 21) / (40 - 21))
    table = {
        1: (0.10, 0.0), 2: (0.05, 0.0), 3: (0.01, 0.0), 4: (0.15, 0.0),
        5: (0.01 + 0.14 * (tp - 1) / 254, 0.0),
        10: (0.06, 0.4 if tp >= 81 else 0.0),
        11: (0.0, A), 13: (0.0, A), 14: (0.02, A), 16: (0.10, A), 18: (0.05, B), 21: (0.05, B),
    }
    return table[gid]


def np_robot_aabbs(robot, boxes, traj):
    """(H, L, 3) lo, hi from JAX FK frames + numpy box corners (independent of geometry.box_aabbs)."""
    T_frames = np.asarray(jax.vmap(lambda q: kinematics.forward_kinematics(robot, q))(jnp.asarray(traj)))
    Tfb = np.asarray(boxes.T_frame_box)
    half = np.asarray(boxes.half_extents)
    signs = np.array(list(itertools.product([-1.0, 1.0], repeat=3)))
    lo = np.zeros((len(traj), len(boxes.frame), 3))
    hi = np.zeros_like(lo)
    for h in range(len(traj)):
        for l, f in enumerate(boxes.frame):
            T = T_frames[h, f] @ Tfb[l]
            corners = (signs * half[l]) @ T[:3, :3].T + T[:3, 3]
            lo[h, l], hi[h, l] = np_aabb(corners)
    return lo, hi


def np_all_costs(traj, obs_lo, obs_hi, obs_mask, t, robot, boxes):
    """(12,) costs by explicit loops over guides, waypoints/segments, links and obstacles."""
    rlo, rhi = np_robot_aabbs(robot, boxes, traj)
    H, L, _ = rlo.shape
    out = []
    for gid in costs.GUIDE_IDS:
        if t >= 1:
            c, e = ref_schedules(gid, ref_time(t))
        else:
            c, e = 0.0, 0.0
        centre = (obs_lo + obs_hi) / 2
        dims = np.maximum(obs_hi - obs_lo, e) + c
        olo, ohi = centre - dims / 2, centre + dims / 2
        total = 0.0
        for b in range(len(obs_lo)):
            if not obs_mask[b]:
                continue
            for l in range(L):
                if gid <= 5:  # IV: interior waypoints
                    for h in range(1, H - 1):
                        total += np_overlap(rlo[h, l], rhi[h, l], olo[b], ohi[b])
                else:  # SV: all H - 1 segments
                    for h in range(H - 1):
                        slo = np.minimum(rlo[h, l], rlo[h + 1, l])
                        shi = np.maximum(rhi[h, l], rhi[h + 1, l])
                        total += np_overlap(slo, shi, olo[b], ohi[b])
        out.append(total)
    return np.array(out)


# ----------------------------------------------------------------------------- fixtures


def random_traj(rng, H, spread=0.4):
    """(H, 7) smooth-ish trajectory near NEUTRAL (within joint limits)."""
    a = panda.NEUTRAL + rng.uniform(-spread, spread, 7)
    b = panda.NEUTRAL + rng.uniform(-spread, spread, 7)
    s = np.linspace(0, 1, H)[:, None]
    q = (1 - s) * a + s * b + 0.05 * rng.standard_normal((H, 7))
    return np.clip(q, panda.JOINT_LIMITS[:, 0], panda.JOINT_LIMITS[:, 1])


def obstacles_near_robot(rng, robot, boxes, traj, B):
    """B boxes centred on random robot box centres (so most overlap), sides 0.02..0.3."""
    rlo, rhi = np_robot_aabbs(robot, boxes, traj)
    h = rng.integers(0, len(traj), B)
    l = rng.integers(0, len(boxes.frame), B)
    c = (rlo[h, l] + rhi[h, l]) / 2 + rng.uniform(-0.1, 0.1, (B, 3))
    d = rng.uniform(0.02, 0.3, (B, 3))
    return c - d / 2, c + d / 2


# jitted once per dtype/shape: t is traced, cfg/robot/boxes are pytrees (cfg has no leaves)
all_costs_j = jax.jit(costs.all_costs)
sum_of_costs_j = jax.jit(costs.sum_of_costs)
value_grad_j = jax.jit(costs.value_and_guidance_gradient)
grad_J_j = jax.jit(jax.grad(costs.sum_of_costs))
guide_gradients_j = jax.jit(costs.guide_gradients)
single_cost_j = jax.jit(costs.single_cost, static_argnums=0)


def make_obs(lo, hi, mask, dtype):
    return costs.ObstacleBoxes(lo=jnp.asarray(lo, dtype), hi=jnp.asarray(hi, dtype), mask=jnp.asarray(mask, bool))


@pytest.fixture
def robot64():
    """float64 robot; the whole test runs inside the x64 context (FK dtype follows it)."""
    with x64():
        robot = kinematics.load_robot(jnp.float64)
        yield robot, geometry.link_boxes(robot)


@pytest.fixture(scope="module")
def robot32():
    robot = kinematics.load_robot(jnp.float32)
    return robot, geometry.link_boxes(robot)


def random_scene(rng, C=5, Y=4, n_cub=3, n_cyl=2):
    q = Rotation.random(C + Y, random_state=rng.integers(1 << 31)).as_quat()  # xyzw
    q = np.roll(q, 1, axis=1)  # wxyz
    cub_mask = np.arange(C) < n_cub
    cyl_mask = np.arange(Y) < n_cyl
    cub_quat = np.where(cub_mask[:, None], q[:C], 0.0)  # padding: all-zero quaternions
    cyl_quat = np.where(cyl_mask[:, None], q[C:], 0.0)
    return Scene(
        cuboid_center=jnp.asarray(np.where(cub_mask[:, None], rng.uniform(-1, 1, (C, 3)), 0.0)),
        cuboid_dims=jnp.asarray(np.where(cub_mask[:, None], rng.uniform(0.05, 0.5, (C, 3)), 0.0)),
        cuboid_quat=jnp.asarray(cub_quat),
        cuboid_mask=jnp.asarray(cub_mask),
        cylinder_center=jnp.asarray(np.where(cyl_mask[:, None], rng.uniform(-1, 1, (Y, 3)), 0.0)),
        cylinder_radius=jnp.asarray(np.where(cyl_mask, rng.uniform(0.02, 0.2, Y), 0.0)),
        cylinder_height=jnp.asarray(np.where(cyl_mask, rng.uniform(0.05, 0.4, Y), 0.0)),
        cylinder_quat=jnp.asarray(cyl_quat),
        cylinder_mask=jnp.asarray(cyl_mask),
    )


# ----------------------------------------------------------------------------- obstacles


def test_obstacle_aabbs_match_corner_enumeration():
    rng = np.random.default_rng(1)
    with x64():
        scene = random_scene(rng)
        ob = costs.obstacle_aabbs(scene)
        lo, hi, mask = np.asarray(ob.lo), np.asarray(ob.hi), np.asarray(ob.mask)
    assert lo.shape == (9, 3) and mask.tolist() == [1, 1, 1, 0, 0, 1, 1, 0, 0]
    for i in range(3):
        ref = np_aabb(np_box_corners(np.asarray(scene.cuboid_center[i]), np.asarray(scene.cuboid_dims[i]),
                                     np.asarray(scene.cuboid_quat[i])))
        np.testing.assert_allclose(lo[i], ref[0], atol=1e-12)
        np.testing.assert_allclose(hi[i], ref[1], atol=1e-12)
    for j in range(2):
        r, h = float(scene.cylinder_radius[j]), float(scene.cylinder_height[j])
        ref = np_aabb(np_box_corners(np.asarray(scene.cylinder_center[j]), np.array([2 * r, 2 * r, h]),
                                     np.asarray(scene.cylinder_quat[j])))
        np.testing.assert_allclose(lo[5 + j], ref[0], atol=1e-12)
        np.testing.assert_allclose(hi[5 + j], ref[1], atol=1e-12)
        # the (2r, 2r, h) box really contains the cylinder: sample its surface
        R = Rotation.from_quat(np.roll(np.asarray(scene.cylinder_quat[j]), -1)).as_matrix()
        a = rng.uniform(0, 2 * np.pi, 2000)
        z = rng.uniform(-h / 2, h / 2, 2000)
        pts = np.stack([r * np.cos(a), r * np.sin(a), z], 1) @ R.T + np.asarray(scene.cylinder_center[j])
        assert (pts >= lo[5 + j] - 1e-12).all() and (pts <= hi[5 + j] + 1e-12).all()
    # padding: exactly zero boxes, finite
    assert np.all(lo[~mask] == 0) and np.all(hi[~mask] == 0)


def test_obstacle_aabbs_on_the_host_match_jax_to_the_last_bits():
    # the planner computes the boxes from numpy leaves (its host stage); numpy's float32 division rounds
    # correctly where XLA's CPU division may not, so the two agree to the last bits
    rng = np.random.default_rng(5)
    for _ in range(20):
        scene = random_scene(rng, C=12, Y=6, n_cub=int(rng.integers(0, 13)), n_cyl=int(rng.integers(0, 7)))
        scene = jax.tree_util.tree_map(lambda a: a.astype(jnp.float32) if a.dtype == jnp.float64 else a, scene)
        host = jax.tree_util.tree_map(np.asarray, scene)
        for frames in (False, True):
            a, b = costs.obstacle_aabbs(host, frames), costs.obstacle_aabbs(scene, frames)
            for name in ("lo", "hi", "mask") + (("rot", "half") if frames else ()):
                x, y = getattr(a, name), np.asarray(getattr(b, name))
                assert isinstance(x, np.ndarray) and x.dtype == y.dtype and x.shape == y.shape, name
                if name == "mask":
                    np.testing.assert_array_equal(x, y)
                else:  # a few units in the last place of the array's largest entry (rotations near 0 differ more
                    # in relative terms: their rounding errors are those of the unit entries they came from)
                    np.testing.assert_allclose(x, y, rtol=0, atol=4 * float(np.spacing(np.abs(y).max())))
            if not frames:
                assert a.rot is None and a.half is None


def test_obstacle_aabbs_padding_has_zero_gradient():
    rng = np.random.default_rng(2)
    scene = random_scene(rng)
    f = lambda cq, cd, yq: jnp.sum(costs.obstacle_aabbs(
        scene.replace(cuboid_quat=cq, cuboid_dims=cd, cylinder_quat=yq)).hi ** 2)
    gq, gd, gy = jax.jit(jax.grad(f, argnums=(0, 1, 2)))(scene.cuboid_quat, scene.cuboid_dims, scene.cylinder_quat)
    for leaf in (gq, gd, gy):
        assert np.all(np.isfinite(np.asarray(leaf)))
    assert np.all(np.asarray(gq)[3:] == 0) and np.all(np.asarray(gd)[3:] == 0) and np.all(np.asarray(gy)[2:] == 0)
    assert np.abs(np.asarray(gd)[:3]).max() > 0


# ----------------------------------------------------------------------------- schedules


def test_schedules_at_breakpoints():
    g = {gid: p for gid, p in zip(costs.GUIDE_IDS, costs.edmp_guides())}
    A = g[11].expansion
    B = g[18].expansion
    f = lambda s, tp: float(s(jnp.asarray(tp, jnp.float32)))
    for tp, want in [(1, 0), (10, 0), (21, 0), (85.5, 0.2), (150, 0.4), (200, 0.4), (255, 0.4)]:
        assert abs(f(A, tp) - want) < 1e-6, (tp, f(A, tp))
    assert f(A, 22) > 0
    for tp, want in [(1, 0), (20, 0), (20.9, 0), (21, 0.13793103), (40, 0.4), (41, 0.4), (255, 0.4)]:
        assert abs(f(B, tp) - want) < 1e-6, (tp, f(B, tp))
    assert abs(f(B, 30.5) - (0.13793103 + 0.4) / 2) < 1e-6
    c5 = g[5].clearance
    for tp in [1, 2, 100, 128, 254, 255]:
        assert abs(f(c5, tp) - (0.01 + 0.14 * (tp - 1) / 254)) < 1e-6
    e10 = g[10].expansion
    assert f(e10, 80.99) == 0 and f(e10, 81) == pytest.approx(0.4) and f(e10, 255) == pytest.approx(0.4)
    for gid in (1, 2, 3, 4, 5, 10):
        for tp in (1, 100, 255):
            assert f(g[gid].scale, tp) == pytest.approx(1.4 + (tp - 1) / 255)
    for gid, s in [(11, 0.05), (13, 0.01), (14, 0.1), (16, 0.1), (18, 0.05), (21, 0.1)]:
        assert f(g[gid].scale, 17) == pytest.approx(s) and g[gid].normalize == 1.0
    # every schedule against the independent table, on a grid of EDMP times
    for gid, p in g.items():
        for tp in np.linspace(1, 255, 97):
            c, e = ref_schedules(gid, tp)
            assert abs(f(p.clearance, tp) - c) < 1e-6 and abs(f(p.expansion, tp) - e) < 1e-6, (gid, tp)


def test_time_mapping_and_raw_sizes_at_t0():
    cfg = costs.CostConfig.paper_default()
    assert float(cfg.edmp_time(1)) == pytest.approx(1.0)
    assert float(cfg.edmp_time(256)) == pytest.approx(255.0)
    ob = make_obs(np.zeros((1, 3)), np.full((1, 3), 0.01), [True], jnp.float32)
    dims = lambda t: np.asarray(costs.guide_obstacles(ob, t, cfg, (5,)).hi - costs.guide_obstacles(ob, t, cfg, (5,)).lo)[0, 0]
    # guide 10: expansion 0.4 from t' >= 81, i.e. our t >= 82 (t'(81) = 80.69, t'(82) = 81.68)
    np.testing.assert_allclose(dims(81), [0.01 + 0.06] * 3, atol=1e-6)
    np.testing.assert_allclose(dims(82), [0.4 + 0.06] * 3, atol=1e-6)
    np.testing.assert_allclose(dims(0), [0.01] * 3, atol=1e-7)  # t = 0: raw sizes
    assert costs.CostConfig(T=255).edmp_time(37) == pytest.approx(37.0)


# ----------------------------------------------------------------------------- values


def test_overlap_volume_monte_carlo():
    rng = np.random.default_rng(3)
    n = 200_000
    for _ in range(5):
        alo = rng.uniform(-0.2, 0.0, 3)
        ahi = alo + rng.uniform(0.1, 0.4, 3)
        blo = rng.uniform(-0.2, 0.1, 3)
        bhi = blo + rng.uniform(0.1, 0.4, 3)
        v = float(costs.overlap_volume(*(jnp.asarray(x, jnp.float32) for x in (alo, ahi, blo, bhi))))
        pts = rng.uniform(alo, ahi, (n, 3))
        inside = np.all((pts >= blo) & (pts <= bhi), axis=1)
        vol_a = np.prod(ahi - alo)
        p = inside.mean()
        est = vol_a * p
        sigma = vol_a * np.sqrt(max(p * (1 - p), 1e-12) / n)
        assert abs(v - est) <= 5 * sigma + 1e-9, (v, est, sigma)
        assert v == pytest.approx(np_overlap(alo, ahi, blo, bhi), rel=1e-5, abs=1e-9)


@pytest.mark.parametrize("t", [0, 1, 22, 60, 100, 200, 256])
def test_all_costs_match_numpy_reference(robot64, t):
    robot, boxes = robot64
    rng = np.random.default_rng(10 + t)
    H, B = 6, 6
    traj = random_traj(rng, H)
    lo, hi = obstacles_near_robot(rng, robot, boxes, traj, B)
    mask = np.array([1, 1, 1, 1, 1, 0], bool)
    ref = np_all_costs(traj, lo, hi, mask, t, robot, boxes)
    with x64():
        got = np.asarray(all_costs_j(jnp.asarray(traj), make_obs(lo, hi, mask, jnp.float64), t,
                                         costs.CostConfig.paper_default(), robot, boxes))
        J = float(sum_of_costs_j(jnp.asarray(traj), make_obs(lo, hi, mask, jnp.float64), t,
                                     costs.CostConfig.paper_default(), robot, boxes))
        s3 = float(single_cost_j(8, jnp.asarray(traj), make_obs(lo, hi, mask, jnp.float64), t,
                                     costs.CostConfig.paper_default(), robot, boxes))
    assert ref.max() > 1e-4  # the fixture really overlaps
    np.testing.assert_allclose(got, ref, rtol=1e-6, atol=1e-12)
    assert J == pytest.approx(ref.sum(), rel=1e-6)
    assert s3 == pytest.approx(ref[8], rel=1e-6, abs=1e-12)


def test_scales_and_weights(robot64):
    robot, boxes = robot64
    rng = np.random.default_rng(4)
    traj = random_traj(rng, 6)
    lo, hi = obstacles_near_robot(rng, robot, boxes, traj, 6)
    t = 120
    w = tuple(float(x) for x in rng.uniform(0, 2, 12))
    with x64():
        obs = make_obs(lo, hi, np.ones(6, bool), jnp.float64)
        raw = np.asarray(all_costs_j(jnp.asarray(traj), obs, t, costs.CostConfig(), robot, boxes))
        cfg = costs.CostConfig(weights=w, apply_scales=True)
        J = float(sum_of_costs_j(jnp.asarray(traj), obs, t, cfg, robot, boxes))
        # J from the twelve raw costs (the ensemble's guide pass), with and without guides switched off
        assert float(costs.combine_costs(jnp.asarray(raw), t, cfg)) == pytest.approx(J, rel=1e-12)
        off = costs.CostConfig(weights=tuple(0.0 if i in (2, 7) else x for i, x in enumerate(w)), apply_scales=True)
        assert off.active() != cfg.active()
        assert float(costs.combine_costs(jnp.asarray(raw), t, off)) == pytest.approx(
            float(sum_of_costs_j(jnp.asarray(traj), obs, t, off, robot, boxes)), rel=1e-12)
    tp = ref_time(t)
    scale = np.array([1.4 + (tp - 1) / 255] * 6 + [0.05, 0.01, 0.1, 0.1, 0.05, 0.1])
    assert J == pytest.approx(float(np.sum(np.array(w) * scale * raw)), rel=1e-9)


def test_batched_value_and_gradient_equal_loop(robot32):
    robot, boxes = robot32
    rng = np.random.default_rng(5)
    K, H = 4, 8
    trajs = np.stack([random_traj(rng, H) for _ in range(K)]).astype(np.float32)
    lo, hi = obstacles_near_robot(rng, robot, boxes, trajs[0], 6)
    obs = make_obs(lo, hi, np.ones(6, bool), jnp.float32)
    cfg = costs.CostConfig.paper_default()
    J, g = jax.jit(costs.batched_value_and_gradient)(jnp.asarray(trajs), obs, 50, cfg, robot, boxes)
    assert J.shape == (K,) and g.shape == (K, H, 7)
    for k in range(K):
        one = np.asarray(all_costs_j(jnp.asarray(trajs[k]), obs, 50, cfg, robot, boxes))
        Jk, gk = value_grad_j(jnp.asarray(trajs[k]), obs, 50, cfg, robot, boxes)
        assert float(J[k]) == pytest.approx(one.sum(), rel=1e-5)
        np.testing.assert_allclose(np.asarray(g[k]), np.asarray(gk), rtol=1e-5, atol=1e-7)
    assert float(J.max()) > 0


# ----------------------------------------------------------------------------- gradients


def central_fd(f, x, eps=1e-6):
    """d f / d x by central differences; f may return an array (output axes first)."""
    cols = []
    for idx in np.ndindex(x.shape):
        xp, xm = x.copy(), x.copy()
        xp[idx] += eps
        xm[idx] -= eps
        cols.append((np.asarray(f(xp)) - np.asarray(f(xm))) / (2 * eps))
    g = np.stack(cols, axis=-1)
    return g.reshape(g.shape[:-1] + x.shape)


@pytest.mark.parametrize("t", [0, 100, 256])
def test_gradient_matches_finite_differences(robot64, t):
    robot, boxes = robot64
    rng = np.random.default_rng(20 + t)
    H = 6
    traj = random_traj(rng, H)
    lo, hi = obstacles_near_robot(rng, robot, boxes, traj, 6)
    cfg = costs.CostConfig.paper_default()
    with x64():
        obs = make_obs(lo, hi, np.ones(6, bool), jnp.float64)
        J = lambda x: sum_of_costs_j(x, obs, t, cfg, robot, boxes)
        fd = central_fd(lambda x: float(J(jnp.asarray(x))), traj)
        g_auto = np.asarray(grad_J_j(jnp.asarray(traj), obs, t, cfg, robot, boxes))
        Jv, g_guid = value_grad_j(jnp.asarray(traj), obs, t, cfg, robot, boxes)
    assert np.abs(fd).max() > 1e-3
    np.testing.assert_allclose(g_auto, fd, rtol=1e-5, atol=1e-8)
    np.testing.assert_allclose(np.asarray(g_guid), fd, rtol=1e-5, atol=1e-8)
    assert float(Jv) == pytest.approx(float(J(jnp.asarray(traj))), rel=1e-12)
    # IV excludes the endpoints, SV includes them: the endpoints still get (SV) gradient here
    assert np.abs(fd[0]).max() > 0 or np.abs(fd[-1]).max() > 0


def test_edmp_normalised_gradient(robot64):
    robot, boxes = robot64
    rng = np.random.default_rng(7)
    H = 6
    traj = random_traj(rng, H)
    lo, hi = obstacles_near_robot(rng, robot, boxes, traj, 6)
    t = 180
    cfg = costs.CostConfig.edmp()
    with x64():
        obs = make_obs(lo, hi, np.ones(6, bool), jnp.float64)
        per = np.asarray(guide_gradients_j(jnp.asarray(traj), obs, t, cfg, robot, boxes))
        _, g = value_grad_j(jnp.asarray(traj), obs, t, cfg, robot, boxes)
        # every guide's gradient against central differences of all_costs (one FD sweep)
        raw_cfg = costs.CostConfig()  # raw costs do not depend on scales/normalisation
        fd = central_fd(lambda x: np.asarray(all_costs_j(jnp.asarray(x), obs, t, raw_cfg, robot, boxes)), traj)
    assert np.abs(per).max() > 1e-3
    np.testing.assert_allclose(per, fd, rtol=1e-5, atol=1e-8)
    tp = ref_time(t)
    scale = np.array([1.4 + (tp - 1) / 255] * 6 + [0.05, 0.01, 0.1, 0.1, 0.05, 0.1])
    ref = np.zeros_like(traj)
    for i in range(12):
        gi = per[i]
        nrm = np.linalg.norm(gi)
        if i >= 6 and nrm > 0:
            gi = gi / nrm
        elif i >= 6:
            gi = np.zeros_like(gi)
        ref += scale[i] * gi
    np.testing.assert_allclose(np.asarray(g), ref, rtol=1e-9, atol=1e-12)


def test_zero_when_far_and_padding_adds_nothing(robot32):
    robot, boxes = robot32
    rng = np.random.default_rng(8)
    traj = jnp.asarray(random_traj(rng, 8), jnp.float32)
    far_lo = np.array([[5.0, 5.0, 5.0], [-6.0, 3.0, 0.0]] + [[0.0, 0.0, 0.3]] * 4)
    far = make_obs(far_lo, far_lo + 0.3, [True, True] + [False] * 4, jnp.float32)
    for cfg in (costs.CostConfig.paper_default(), costs.CostConfig.edmp()):
        for t in (0, 100, 256):
            c = all_costs_j(traj, far, t, cfg, robot, boxes)
            J, g = value_grad_j(traj, far, t, cfg, robot, boxes)
            assert np.all(np.asarray(c) == 0) and float(J) == 0 and np.all(np.asarray(g) == 0)
    # masked entries sitting on the robot (and degenerate/garbage sizes) change nothing
    lo, hi = obstacles_near_robot(rng, robot, boxes, np.asarray(traj), 3)
    real = make_obs(np.concatenate([lo, np.zeros((3, 3))]), np.concatenate([hi, np.zeros((3, 3))]),
                    [True] * 3 + [False] * 3, jnp.float32)
    pad_lo = np.concatenate([lo, lo[:2], np.full((1, 3), 0.1)])
    pad_hi = np.concatenate([hi, hi[:2] + 0.2, np.full((1, 3), 0.1)])  # garbage and degenerate
    padded = make_obs(pad_lo, pad_hi, [True] * 3 + [False] * 3, jnp.float32)
    for cfg in (costs.CostConfig.paper_default(), costs.CostConfig.edmp()):
        a = value_grad_j(traj, real, 150, cfg, robot, boxes)
        b = value_grad_j(traj, padded, 150, cfg, robot, boxes)
        assert float(a[0]) > 0 and float(a[0]) == float(b[0])
        np.testing.assert_array_equal(np.asarray(a[1]), np.asarray(b[1]))


def test_normalize_gradient_zero_is_safe():
    z = jnp.zeros((4, 7))
    assert np.all(np.asarray(costs.normalize_gradient(z, 1.0)) == 0)
    # and differentiating through it at zero stays finite (the double-where)
    d = jax.grad(lambda g: jnp.sum(costs.normalize_gradient(g, 1.0)))(z)
    assert np.all(np.isfinite(np.asarray(d)))
    g = jnp.arange(28.0).reshape(4, 7)
    np.testing.assert_allclose(np.linalg.norm(np.asarray(costs.normalize_gradient(g, 1.0))), 1.0, rtol=1e-6)
    np.testing.assert_allclose(np.asarray(costs.normalize_gradient(g, 0.5)),
                               0.5 * np.asarray(g) + 0.5 * np.asarray(g) / np.linalg.norm(np.asarray(g)), rtol=1e-6)


# ----------------------------------------------------------------------------- fuzzing


def _fuzz_case(robot, boxes, data):
    H = 8
    traj = np.array(data.draw(st.lists(st.floats(-3.0, 3.0), min_size=H * 7, max_size=H * 7))).reshape(H, 7)
    B = 6
    c = np.array(data.draw(st.lists(st.floats(-0.8, 0.8), min_size=B * 3, max_size=B * 3))).reshape(B, 3)
    c[:, 2] += 0.4
    # sides include exact zeros (degenerate boxes)
    d = np.array(data.draw(st.lists(st.sampled_from([0.0, 0.0, 1e-9, 0.05, 0.3, 1.0]), min_size=B * 3, max_size=B * 3))).reshape(B, 3)
    mask = np.array(data.draw(st.lists(st.booleans(), min_size=B, max_size=B)))
    t = data.draw(st.integers(0, 256))
    obs = make_obs(c - d / 2, c + d / 2, mask, jnp.float32)
    return jnp.asarray(traj, jnp.float32), obs, t


_CONFIGS = (costs.CostConfig.paper_default(), costs.CostConfig.edmp())


def _check_fuzz(robot, boxes, data):
    traj, obs, t = _fuzz_case(robot, boxes, data)
    for cfg in _CONFIGS:
        c = all_costs_j(traj, obs, t, cfg, robot, boxes)
        J, g = value_grad_j(traj, obs, t, cfg, robot, boxes)
        g2 = grad_J_j(traj, obs, t, _CONFIGS[0], robot, boxes)
        assert np.all(np.isfinite(np.asarray(c))) and np.all(np.asarray(c) >= 0)
        assert np.isfinite(float(J)) and np.all(np.isfinite(np.asarray(g))) and np.all(np.isfinite(np.asarray(g2)))


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_fuzz_nan_free(robot32, data):
    _check_fuzz(*robot32, data)


@pytest.mark.slow
@settings(max_examples=1000, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_fuzz_nan_free_many(robot32, data):
    _check_fuzz(*robot32, data)


def test_degenerate_everything_zero_is_nan_free(robot32):
    robot, boxes = robot32
    traj = jnp.zeros((8, 7), jnp.float32)
    obs = make_obs(np.zeros((6, 3)), np.zeros((6, 3)), [True, False, True] * 2, jnp.float32)
    for cfg in (costs.CostConfig.paper_default(), costs.CostConfig.edmp()):
        for t in (0, 1, 256):
            J, g = value_grad_j(traj, obs, t, cfg, robot, boxes)
            assert np.isfinite(float(J)) and np.all(np.isfinite(np.asarray(g)))


def test_compact_obstacles_keeps_costs_and_gradient(robot32):
    """Packing the real boxes into a small bucket: same J and gradient as the padded scene."""
    robot, boxes = robot32
    rng = np.random.default_rng(21)
    traj = jnp.asarray(random_traj(rng, 8), jnp.float32)
    lo, hi = obstacles_near_robot(rng, robot, boxes, np.asarray(traj), 5)
    # real boxes scattered among 19 padding slots (as in a 40 + 40 padded scene)
    slots = np.sort(rng.choice(24, 5, replace=False))
    P_lo, P_hi, mask = np.zeros((24, 3)), np.zeros((24, 3)), np.zeros(24, bool)
    P_lo[slots], P_hi[slots], mask[slots] = lo, hi, True
    padded = make_obs(P_lo, P_hi, mask, jnp.float32)
    small = costs.compact_obstacles(padded)
    assert small.lo.shape == (8, 3) and int(np.sum(np.asarray(small.mask))) == 5
    np.testing.assert_array_equal(np.asarray(small.lo)[:5], P_lo[slots].astype(np.float32))
    assert costs.bucket_size(0) == 8 and costs.bucket_size(8) == 8 and costs.bucket_size(9) == 16
    with pytest.raises(ValueError):
        costs.compact_obstacles(padded, size=4)
    cfg = costs.CostConfig.paper_default()
    for t in (0, 120, 256):
        a = value_grad_j(traj, padded, t, cfg, robot, boxes)
        b = value_grad_j(traj, small, t, cfg, robot, boxes)
        assert float(a[0]) > 0
        assert float(b[0]) == pytest.approx(float(a[0]), rel=1e-6)
        # float32 summation order differs (cancelling terms): compare at the array's scale
        ga, gb = np.asarray(a[1]), np.asarray(b[1])
        np.testing.assert_allclose(gb, ga, rtol=1e-5, atol=1e-6 * np.abs(ga).max())


# ----------------------------------------------------------------------------- obstacles in their own frames


def rotated_obstacles_near_robot(rng, robot, boxes, traj, n, quat=None):
    """A Scene of n rotated cuboids centred near random robot box centres (so most overlap)."""
    rlo, rhi = np_robot_aabbs(robot, boxes, traj)
    h, l = rng.integers(0, len(traj), n), rng.integers(0, len(boxes.frame), n)
    c = (rlo[h, l] + rhi[h, l]) / 2 + rng.uniform(-0.1, 0.1, (n, 3))
    q = np.roll(Rotation.random(n, random_state=rng.integers(1 << 31)).as_quat(), 1, axis=1) if quat is None \
        else np.tile(quat, (n, 1))
    z = lambda *s: jnp.zeros(s)
    return Scene(cuboid_center=jnp.asarray(c), cuboid_dims=jnp.asarray(rng.uniform(0.05, 0.4, (n, 3))),
                 cuboid_quat=jnp.asarray(q), cuboid_mask=jnp.ones(n, bool), cylinder_center=z(1, 3),
                 cylinder_radius=z(1), cylinder_height=z(1), cylinder_quat=z(1, 4), cylinder_mask=jnp.zeros(1, bool))


def np_oriented_costs(traj, scene, t, robot, boxes):
    """(12,) costs with each robot box bounded in each cuboid's own frame (corner enumeration), by loops."""
    T_frames = np.asarray(jax.vmap(lambda q: kinematics.forward_kinematics(robot, q))(jnp.asarray(traj)))
    Tfb, half = np.asarray(boxes.T_frame_box), np.asarray(boxes.half_extents)
    signs = np.array(list(itertools.product([-1.0, 1.0], repeat=3)))
    cen, dims = np.asarray(scene.cuboid_center), np.asarray(scene.cuboid_dims)
    Rs = Rotation.from_quat(np.roll(np.asarray(scene.cuboid_quat), -1, axis=1)).as_matrix()
    H, L = len(traj), len(boxes.frame)
    out = []
    for gid in costs.GUIDE_IDS:
        c, e = ref_schedules(gid, ref_time(t)) if t >= 1 else (0.0, 0.0)
        total = 0.0
        for b in range(len(cen)):
            d = np.maximum(dims[b], e) + c
            olo, ohi = -d / 2, d / 2
            lo, hi = np.zeros((H, L, 3)), np.zeros((H, L, 3))
            for h in range(H):
                for l, f in enumerate(boxes.frame):
                    T = T_frames[h, f] @ Tfb[l]
                    corners = ((signs * half[l]) @ T[:3, :3].T + T[:3, 3] - cen[b]) @ Rs[b]  # into b's frame
                    lo[h, l], hi[h, l] = np_aabb(corners)
            for l in range(L):
                if gid <= 5:
                    total += sum(np_overlap(lo[h, l], hi[h, l], olo, ohi) for h in range(1, H - 1))
                else:
                    total += sum(np_overlap(np.minimum(lo[h, l], lo[h + 1, l]), np.maximum(hi[h, l], hi[h + 1, l]),
                                            olo, ohi) for h in range(H - 1))
        out.append(total)
    return np.array(out)


ORIENTED = costs.CostConfig(obstacle_frame="oriented")


@pytest.mark.parametrize("t", [0, 60, 256])
def test_oriented_costs_match_numpy_reference(robot64, t):
    robot, boxes = robot64
    rng = np.random.default_rng(40 + t)
    traj = random_traj(rng, 5)
    with x64():
        scene = rotated_obstacles_near_robot(rng, robot, boxes, traj, 4)
        ob = costs.compact_obstacles(costs.obstacle_aabbs(scene), multiple=8)  # padded: 4 dead boxes
        got = np.asarray(all_costs_j(jnp.asarray(traj), ob, t, ORIENTED, robot, boxes))
        world = np.asarray(all_costs_j(jnp.asarray(traj), ob, t, costs.CostConfig(), robot, boxes))
        J = float(sum_of_costs_j(jnp.asarray(traj), ob, t, ORIENTED, robot, boxes))
    ref = np_oriented_costs(traj, scene, t, robot, boxes)
    assert ref.max() > 1e-4
    np.testing.assert_allclose(got, ref, rtol=1e-6, atol=1e-12)
    assert J == pytest.approx(ref.sum(), rel=1e-6)
    if t == 0:  # raw sizes: the world AABBs of rotated boxes hold space they do not (inflated, either may be larger)
        assert world.sum() > got.sum()


def test_oriented_costs_equal_world_costs_for_axis_aligned_obstacles(robot64):
    robot, boxes = robot64
    rng = np.random.default_rng(7)
    traj = random_traj(rng, 6)
    with x64():
        scene = rotated_obstacles_near_robot(rng, robot, boxes, traj, 5, quat=np.array([1.0, 0, 0, 0]))
        ob = costs.obstacle_aabbs(scene)
        for t in (0, 100, 256):
            a = value_grad_j(jnp.asarray(traj), ob, t, ORIENTED, robot, boxes)
            b = value_grad_j(jnp.asarray(traj), ob, t, costs.CostConfig(), robot, boxes)
            assert float(b[0]) > 1e-4
            assert float(a[0]) == pytest.approx(float(b[0]), rel=1e-9)
            np.testing.assert_allclose(np.asarray(a[1]), np.asarray(b[1]), rtol=1e-7, atol=1e-12)
            np.testing.assert_allclose(np.asarray(all_costs_j(jnp.asarray(traj), ob, t, ORIENTED, robot, boxes)),
                                       np.asarray(all_costs_j(jnp.asarray(traj), ob, t, costs.CostConfig(), robot, boxes)),
                                       rtol=1e-9, atol=1e-14)


def test_oriented_gradient_matches_finite_differences_and_the_per_guide_path(robot64):
    robot, boxes = robot64
    rng = np.random.default_rng(8)
    traj = random_traj(rng, 5)
    with x64():
        ob = costs.obstacle_aabbs(rotated_obstacles_near_robot(rng, robot, boxes, traj, 4))
        J = lambda x: float(sum_of_costs_j(jnp.asarray(x), ob, 100, ORIENTED, robot, boxes))
        fd = central_fd(J, traj)
        Jv, g = value_grad_j(jnp.asarray(traj), ob, 100, ORIENTED, robot, boxes)
        # each guide's gradient (one robot-box copy per guide, the normalising path's layout) sums to it
        each = np.asarray(guide_gradients_j(jnp.asarray(traj), ob, 100, ORIENTED, robot, boxes))
    assert np.abs(fd).max() > 1e-3
    np.testing.assert_allclose(np.asarray(g), fd, rtol=1e-5, atol=1e-8)
    assert float(Jv) == pytest.approx(J(traj), rel=1e-12)
    np.testing.assert_allclose(each.sum(0), np.asarray(g), rtol=1e-9, atol=1e-12)


def _paired_overlap_sum_autodiff(r_lo, r_hi, o_lo, o_hi, o_mask):
    """The form paired_overlap_sum replaced (autodiff through min / max / where): its reference."""
    d = jnp.minimum(r_hi, o_hi[:, None, :]) - jnp.maximum(r_lo, o_lo[:, None, :])
    live = (d[..., 0] > 0) & (d[..., 1] > 0) & (d[..., 2] > 0) & o_mask[:, None]
    d = jnp.where(live[..., None], d, 0.0)
    return jnp.sum(d[..., 0] * d[..., 1] * d[..., 2])


def test_paired_overlap_sum_vjp_equals_autodiff_including_ties_and_dead_slots():
    rng = np.random.default_rng(11)
    B, N = 5, 40
    with x64():
        o_c = rng.uniform(-0.2, 0.2, (B, 3))
        o_h = rng.uniform(0.05, 0.2, (B, 3))
        o_lo, o_hi = jnp.asarray(o_c - o_h), jnp.asarray(o_c + o_h)
        c = o_c[:, None, :] + rng.uniform(-0.3, 0.3, (B, N, 3))
        h = rng.uniform(0.02, 0.15, (B, N, 3))
        r_lo, r_hi = c - h, c + h
        # boxes inside their obstacle but for one face that ties with the obstacle's: the 1/2 : 1/2 split
        r_lo[:2, :4], r_hi[:2, :4] = o_c[:2, None] - o_h[:2, None] / 2, o_c[:2, None] + o_h[:2, None] / 2
        r_hi[0, :4, 0] = np.asarray(o_hi)[0, 0]
        r_lo[1, :4, 1] = np.asarray(o_lo)[1, 1]
        r_lo, r_hi = jnp.asarray(r_lo), jnp.asarray(r_hi)
        mask = jnp.asarray([True, True, True, False, True])  # a dead slot overlaps too and must count nothing
        args = (r_lo, r_hi, o_lo, o_hi, mask)
        v, g = jax.value_and_grad(costs.paired_overlap_sum, argnums=(0, 1, 2, 3))(*args)
        v_ref, g_ref = jax.value_and_grad(_paired_overlap_sum_autodiff, argnums=(0, 1, 2, 3))(*args)
        dead = _paired_overlap_sum_autodiff(r_lo, r_hi, o_lo, o_hi, jnp.ones(B, bool)) - v_ref
    assert float(v_ref) > 1e-3 and float(dead) > 1e-5
    assert float(v) == pytest.approx(float(v_ref), rel=1e-12)
    # the tied face moves half the face area (dy dz of a box o_h wide in y and z): the split, in both forms
    assert np.asarray(g_ref[1])[0, 0, 0] == pytest.approx(0.5 * o_h[0, 1] * o_h[0, 2], rel=1e-12)
    for a, b in zip(g, g_ref):
        assert np.abs(np.asarray(b)).max() > 0
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-12, atol=1e-15)


def test_obstacle_frames_carry_through_packing_and_are_checked(robot32):
    robot, boxes = robot32
    rng = np.random.default_rng(9)
    scene = random_scene(rng)
    ob = costs.obstacle_aabbs(scene)
    mask = np.asarray(ob.mask)
    R = Rotation.from_quat(np.roll(np.asarray(scene.cuboid_quat)[:3], -1, axis=1)).as_matrix()
    np.testing.assert_allclose(np.asarray(ob.rot)[:3], R, atol=1e-5)
    np.testing.assert_allclose(np.asarray(ob.half)[:3], np.asarray(scene.cuboid_dims)[:3] / 2, atol=1e-7)
    packed = costs.compact_obstacles(ob, 16)
    n = int(mask.sum())
    np.testing.assert_array_equal(np.asarray(packed.rot)[:n], np.asarray(ob.rot)[mask])
    np.testing.assert_array_equal(np.asarray(packed.half)[:n], np.asarray(ob.half)[mask])
    np.testing.assert_array_equal(np.asarray(packed.rot)[n:], np.broadcast_to(np.eye(3), (16 - n, 3, 3)))
    assert not np.asarray(packed.half)[n:].any()
    assert ORIENTED.replace(kernel="pallas").use_kernel() is None  # the kernel pairs world AABBs only
    with pytest.raises(ValueError, match="obstacle_frame"):
        costs.CostConfig(obstacle_frame="local")
    bare = costs.ObstacleBoxes(lo=ob.lo, hi=ob.hi, mask=ob.mask)
    with pytest.raises(ValueError, match="rot and half"):
        costs.sum_of_costs(jnp.zeros((4, 7)), bare, 10, ORIENTED, robot, boxes)
