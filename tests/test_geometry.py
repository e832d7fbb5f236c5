"""Robot boxes: sizes against EDMP's table, and containment of MuJoCo's world mesh vertices."""
from __future__ import annotations


import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mujoco_reference import raw_panda_model

from socdiff_jax.robot import geometry, panda
from socdiff_jax.robot.kinematics import load_robot

# EDMP's table (edmp_costs.md, "Robot boxes"): full sizes (m), an independent reference.
EDMP_SIZES = {
    "link1": (0.1102, 0.1846, 0.2470),
    "link2": (0.1101, 0.2492, 0.1846),
    "link3": (0.1922, 0.1661, 0.1762),
    "link4": (0.1928, 0.1792, 0.1663),
    "link5": (0.1101, 0.1850, 0.3167),
    "link6": (0.1802, 0.1329, 0.1006),
    "link7": (0.1253, 0.1252, 0.0549),
    "hand": (0.0633, 0.2044, 0.0919),
    "finger": (0.0210, 0.1062, 0.0537),
}
# Which box must contain each MuJoCo body's collision mesh.
BODY_TO_BOX = {f"panda_link{i}": f"link{i}" for i in range(1, 8)} | {
    "panda_hand": "hand",
    "panda_leftfinger": "finger",
    "panda_rightfinger": "finger",
}


def _mujoco_model():
    """MuJoCo's own compile of the same URDF (collision meshes only, nothing fused)."""
    return raw_panda_model()


def _random_q(rng, n):
    lo, hi = panda.JOINT_LIMITS[:, 0], panda.JOINT_LIMITS[:, 1]
    return rng.uniform(lo, hi, size=(n, 7))


def test_sizes_match_edmp_table():
    boxes = geometry.link_boxes(load_robot())
    assert boxes.names == geometry.BOX_NAMES
    sizes = 2 * np.asarray(boxes.half_extents)
    for name, size in zip(boxes.names, sizes):
        np.testing.assert_allclose(size, EDMP_SIZES[name], atol=1e-3, err_msg=name)


def test_offsets_match_edmp():
    boxes = geometry.link_boxes(load_robot())
    T = np.asarray(boxes.T_frame_box)
    np.testing.assert_allclose(T[0, :3, 3], (8.71e-5, -0.03709, -0.06852), atol=1e-3)
    link7 = panda.FRAME_INDEX["panda_link7"]
    assert boxes.frame[7] == boxes.frame[8] == link7
    assert boxes.frame[:7] == tuple(panda.FRAME_INDEX[f"panda_link{i}"] for i in range(1, 8))
    for i, z in ((7, 0.12702), (8, 0.19239)):
        assert abs(T[i, 2, 3] - z) < 1e-3
        yaw = np.arctan2(T[i, 1, 0], T[i, 0, 0])
        np.testing.assert_allclose(yaw, -np.pi / 4, atol=1e-6)
        np.testing.assert_allclose(T[i, 2, :3], (0, 0, 1), atol=1e-6)


def test_mujoco_mesh_vertices_inside_world_aabbs():
    """Every collision vertex, placed by MuJoCo's kinematics, lies in its box's world AABB."""
    import mujoco

    robot = load_robot()
    boxes = geometry.link_boxes(robot)
    m = _mujoco_model()
    d = mujoco.MjData(m)
    fingers = [m.joint(n).qposadr[0] for n in ("panda_finger_joint1", "panda_finger_joint2")]
    aabbs = jax.jit(jax.vmap(lambda q: geometry.link_box_aabbs(robot, boxes, q)))
    qs = _random_q(np.random.default_rng(0), 64)
    lo_all, hi_all = (np.asarray(a) for a in aabbs(jnp.asarray(qs, jnp.float32)))
    worst_out, tight = 0.0, []
    for q, lo, hi in zip(qs, lo_all, hi_all):
        d.qpos[:7] = q
        d.qpos[fingers] = panda.FINGER_OPENING
        mujoco.mj_kinematics(m, d)
        per_box = {}
        for g in range(m.ngeom):
            body = m.body(m.geom_bodyid[g]).name
            if body not in BODY_TO_BOX:
                continue
            mesh = m.geom_dataid[g]
            v = m.mesh_vert[m.mesh_vertadr[mesh] : m.mesh_vertadr[mesh] + m.mesh_vertnum[mesh]]
            world = d.geom_xpos[g] + v @ d.geom_xmat[g].reshape(3, 3).T
            b = geometry.BOX_NAMES.index(BODY_TO_BOX[body])
            worst_out = max(worst_out, float(np.max(lo[b] - world)), float(np.max(world - hi[b])))
            per_box.setdefault(b, []).append(world)
        assert sorted(per_box) == list(range(9))
        # The mesh's own world AABB should nearly fill link1..7's (tight boxes, no slack).
        for b in range(7):
            w = np.concatenate(per_box[b])
            tight.append(np.max(np.abs(w.min(0) - lo[b])))
    assert worst_out < 1e-5, worst_out  # float32 FK: vertices inside up to rounding
    # AABB of a rotated box exceeds the mesh's AABB; only at q = 0-like poses is it tight.
    assert np.min(tight) < 0.05


def test_boxes_tight_in_box_frame():
    """In each box's own frame the MuJoCo-placed vertices touch all six faces (link1..7, hand)."""
    import mujoco

    robot = load_robot()
    boxes = geometry.link_boxes(robot)
    m = _mujoco_model()
    d = mujoco.MjData(m)
    q = _random_q(np.random.default_rng(1), 1)[0]
    d.qpos[:7] = q
    d.qpos[7:9] = panda.FINGER_OPENING
    mujoco.mj_kinematics(m, d)
    T_world_box = np.asarray(geometry.link_box_poses(robot, boxes, jnp.asarray(q, jnp.float32)), np.float64)
    h = np.asarray(boxes.half_extents)
    for g in range(m.ngeom):
        body = m.body(m.geom_bodyid[g]).name
        if body not in BODY_TO_BOX or BODY_TO_BOX[body] == "finger":
            continue
        b = geometry.BOX_NAMES.index(BODY_TO_BOX[body])
        mesh = m.geom_dataid[g]
        v = m.mesh_vert[m.mesh_vertadr[mesh] : m.mesh_vertadr[mesh] + m.mesh_vertnum[mesh]]
        world = d.geom_xpos[g] + v @ d.geom_xmat[g].reshape(3, 3).T
        local = (world - T_world_box[b, :3, 3]) @ T_world_box[b, :3, :3]
        np.testing.assert_allclose(local.max(0), h[b], atol=2e-5, err_msg=body)
        np.testing.assert_allclose(local.min(0), -h[b], atol=2e-5, err_msg=body)


def test_aabbs_equal_corner_min_max():
    """The closed-form world AABB equals min/max over the 8 rotated corners (numpy)."""
    robot = load_robot()
    boxes = geometry.link_boxes(robot)
    q = jnp.asarray(_random_q(np.random.default_rng(2), 1)[0], jnp.float32)
    T = np.asarray(geometry.link_box_poses(robot, boxes, q), np.float64)
    lo, hi = (np.asarray(a) for a in geometry.link_box_aabbs(robot, boxes, q))
    signs = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, 8).T  # (8, 3)
    h = np.asarray(boxes.half_extents, np.float64)
    corners = np.einsum("lij,lcj->lci", T[:, :3, :3], signs[None] * h[:, None]) + T[:, None, :3, 3]
    np.testing.assert_allclose(lo, corners.min(1), atol=1e-6)
    np.testing.assert_allclose(hi, corners.max(1), atol=1e-6)


def test_aabb_gradient_matches_finite_differences_float64():
    with jax.enable_x64(True):
        robot = load_robot(jnp.float64)
        boxes = geometry.link_boxes(robot)
        assert boxes.half_extents.dtype == jnp.float64
        q = jnp.asarray(_random_q(np.random.default_rng(3), 1)[0])
        w = jnp.asarray(np.random.default_rng(4).normal(size=(2, 9, 3)))

        @jax.jit
        def f(q):
            lo, hi = geometry.link_box_aabbs(robot, boxes, q)
            return jnp.sum(w[0] * lo) + jnp.sum(w[1] * hi)

        g = jax.jit(jax.grad(f))(q)
        eps = 1e-6
        fd = np.array([(f(q + eps * e) - f(q - eps * e)) / (2 * eps) for e in jnp.eye(7)])
        np.testing.assert_allclose(np.asarray(g), fd, atol=1e-6)
        assert np.all(np.isfinite(np.asarray(jax.jit(jax.grad(f))(jnp.zeros(7)))))  # exact ties at q = 0


def test_finger_box_covers_both_fingers_symmetrically():
    boxes = geometry.link_boxes(load_robot())
    T = np.asarray(boxes.T_frame_box)[8]
    T_hand = np.asarray(boxes.T_frame_box)[7]
    # Both boxes share the hand's orientation; the finger box sits on the hand's axis.
    np.testing.assert_allclose(T[:3, :3], T_hand[:3, :3], atol=1e-6)
    np.testing.assert_allclose(T[:2, 3], 0.0, atol=1e-4)
    with pytest.raises(ValueError):
        geometry._fixed_chain("panda_link6", "panda_hand")  # joint7 is revolute


def test_closed_form_aabb_gradient_matches_autodiff():
    """link_box_aabbs' closed-form dJ/dq (joint Jacobians from the forward frames) against autodiff's
    transpose of the FK, at random configurations and cotangents, one and vmapped; values equal to rounding."""
    import jax
    import jax.numpy as jnp

    from socdiff_jax.robot import kinematics

    robot = kinematics.load_robot(jnp.float32)
    boxes = geometry.link_boxes(robot)
    rng = np.random.default_rng(3)
    qs = jnp.asarray(rng.uniform(-2.7, 2.7, (16, 7)), jnp.float32)
    g = (jnp.asarray(rng.normal(size=(16, 9, 3)), jnp.float32), jnp.asarray(rng.normal(size=(16, 9, 3)), jnp.float32))

    def grads(fn):
        def one(q, glo, ghi):
            out, vjp = jax.vjp(lambda q: fn(robot, boxes, q), q)
            return out, vjp((glo, ghi))[0]

        return jax.jit(jax.vmap(one))(qs, *g)

    (lo, hi), gq = grads(geometry.link_box_aabbs)
    (lo_r, hi_r), gq_r = grads(geometry.link_box_aabbs_autodiff)
    # the same FK in two programs: bit-identical on Intel CPUs, within 1e-7 m on an AMD EPYC
    np.testing.assert_allclose(np.asarray(lo), np.asarray(lo_r), rtol=0, atol=1e-6)
    np.testing.assert_allclose(np.asarray(hi), np.asarray(hi_r), rtol=0, atol=1e-6)
    scale = np.abs(np.asarray(gq_r)).max(axis=1, keepdims=True)
    err = np.abs(np.asarray(gq) - np.asarray(gq_r))
    np.testing.assert_array_less(err, np.broadcast_to(1e-5 * scale + 1e-7, err.shape))
