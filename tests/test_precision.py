"""No float32 dot of the geometry or the costs may run at TF32 on a GPU.

JAX lets float32 dot products on recent NVIDIA GPUs round their inputs to TF32 unless a dot asks
for full precision. The FK, box poses, AABB reach and cost picks are float32 geometry: every
dot_general in their jaxprs (values and gradients) must carry Precision.HIGHEST. The CPU ignores
the setting, so this is checked on the jaxpr, not on numbers.
"""
import jax
import jax.numpy as jnp
import pytest

from socdiff_jax import costs as C
from socdiff_jax.robot import geometry, ik, kinematics, panda


def _dots(jaxpr):
    """Every dot_general equation in a closed jaxpr, sub-jaxprs included."""
    out = []
    for eqn in jaxpr.eqns:
        if eqn.primitive.name == "dot_general":
            out.append(eqn)
        for v in eqn.params.values():
            subs = v if isinstance(v, (list, tuple)) else [v]
            for s in subs:
                if hasattr(s, "jaxpr") and hasattr(s.jaxpr, "eqns"):
                    out += _dots(s.jaxpr)
                elif hasattr(s, "eqns"):
                    out += _dots(s)
    return out


def _low_precision_f32(jaxpr):
    bad = []
    for e in _dots(jaxpr.jaxpr):
        if any(getattr(v.aval, "dtype", None) == jnp.float32 for v in e.invars):
            p = e.params.get("precision")
            ps = p if isinstance(p, tuple) else (p, p)
            if not all(x == jax.lax.Precision.HIGHEST for x in ps):
                bad.append(str(e)[:160])
    return bad


def test_fk_and_box_aabbs_are_full_precision():
    robot = kinematics.load_robot(jnp.float32)
    boxes = geometry.link_boxes(robot)
    q = jnp.asarray(panda.NEUTRAL, jnp.float32)
    f = lambda q: jnp.sum(geometry.link_box_aabbs(robot, boxes, q)[1])
    jx = jax.make_jaxpr(jax.value_and_grad(f))(q)
    # the FK and the AABB reach are multiply-adds (transforms.small_mm / small_matvec): no dot at
    # all, so nothing can round to TF32, forward or backward
    assert _dots(jx.jaxpr) == [], [str(e)[:120] for e in _dots(jx.jaxpr)]
    assert "mul" in str(jx) and "reduce_sum" in str(jx)


def test_small_products_match_float64_matmul():
    import numpy as np

    from socdiff_jax import transforms

    rng = np.random.default_rng(0)
    a = rng.normal(size=(5, 4, 4))
    b = rng.normal(size=(5, 4, 4))
    v = rng.normal(size=(5, 4))
    got = transforms.small_mm(jnp.asarray(a, jnp.float32), jnp.asarray(b, jnp.float32))
    np.testing.assert_allclose(np.asarray(got), a @ b, rtol=1e-5, atol=1e-5)
    got = transforms.small_mm(jnp.asarray(a, jnp.float32), jnp.asarray(b[0], jnp.float32))  # broadcast batch
    np.testing.assert_allclose(np.asarray(got), a @ b[0], rtol=1e-5, atol=1e-5)
    got = transforms.small_matvec(jnp.asarray(a, jnp.float32), jnp.asarray(v, jnp.float32))
    np.testing.assert_allclose(np.asarray(got), np.einsum("nij,nj->ni", a, v), rtol=1e-5, atol=1e-5)


def test_ik_is_full_precision():
    robot = kinematics.load_robot(jnp.float32)
    T = kinematics.forward_kinematics(robot, jnp.asarray(panda.NEUTRAL, jnp.float32))[-1]
    fn = ik._errors
    jx = jax.make_jaxpr(lambda q: fn(robot, q, T, -1))(jnp.asarray(panda.NEUTRAL, jnp.float32))
    assert _low_precision_f32(jx) == []




@pytest.mark.parametrize("cfg", [C.CostConfig.paper_default(), C.CostConfig.edmp()], ids=["paper", "edmp"])
def test_sum_of_costs_value_and_grad_is_full_precision(cfg):
    """J and dJ/dtraj from a scene of rotated obstacles (the obstacle AABB reach is a dot too)."""
    from socdiff_jax.scene.types import Scene

    robot = kinematics.load_robot(jnp.float32)
    boxes = geometry.link_boxes(robot)
    f32 = lambda a: jnp.asarray(a, jnp.float32)
    scene = Scene(
        cuboid_center=f32([[0.5, 0.0, 0.3], [0.0, 0.0, 0.0]]), cuboid_dims=f32([[0.2, 0.3, 0.1], [0.0, 0.0, 0.0]]),
        cuboid_quat=f32([[0.92, 0.0, 0.0, 0.38], [0.0, 0.0, 0.0, 0.0]]), cuboid_mask=jnp.asarray([True, False]),
        cylinder_center=f32([[0.3, 0.3, 0.2]]), cylinder_radius=f32([0.05]), cylinder_height=f32([0.3]),
        cylinder_quat=f32([[1.0, 0.0, 0.0, 0.0]]), cylinder_mask=jnp.asarray([True]),
    )
    obstacles = C.obstacle_aabbs(scene)
    traj = jnp.tile(jnp.asarray(panda.NEUTRAL, jnp.float32), (8, 1))
    jx = jax.make_jaxpr(lambda tr: C.value_and_guidance_gradient(tr, obstacles, jnp.int32(100), cfg, robot, boxes))(traj)
    # every dot left (none in the FK and AABBs since small_mm; the cost sums may keep some) is full precision
    assert "reduce_sum" in str(jx)
    assert _low_precision_f32(jx) == []
    jo = jax.make_jaxpr(C.obstacle_aabbs)(scene)
    assert _low_precision_f32(jo) == []
