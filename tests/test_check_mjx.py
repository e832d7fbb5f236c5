"""MJX batch check agrees with MuJoCo CPU on a tiny case (MJX compiles for minutes on CPU: slow)."""
import numpy as np
import pytest

from socdiff_jax.check import MeshChecker
from socdiff_jax.check.random_scenes import make_scene
from socdiff_jax.robot import kinematics, panda

IDQ = np.array([1.0, 0, 0, 0])


@pytest.mark.slow
def test_mjx_matches_mujoco_cpu():
    import jax.numpy as jnp

    from socdiff_jax.check import mjx as mjx_check

    robot = kinematics.load_robot()
    q_free = panda.NEUTRAL.copy()
    q_hit = panda.NEUTRAL.copy()
    q_hit[0] = 0.8
    p = np.asarray(kinematics.frame_pose(robot, np.asarray(q_hit, np.float32), "panda_hand"))[:3, 3]
    scene = make_scene(cuboids=[(p, np.full(3, 0.04), IDQ)],
                       cylinders=[(np.array([0.0, -0.6, 0.3]), 0.05, 0.3, IDQ)])
    q_cyl = panda.NEUTRAL.copy()
    q_cyl[0] = -1.5  # swings the arm towards -y, through the cylinder's column
    qs = np.stack([q_free, q_hit, np.zeros(7), q_cyl])  # q = 0: self-collision
    ref = MeshChecker(scene, simplified=True).config_report(qs)
    assert not ref["env_free"].all() and ref["env_free"].any() and not ref["self_free"].all()
    ms = mjx_check.make_mjx_scene(scene, simplified=True)
    env, slf = mjx_check.mjx_check_batch_jit(ms, jnp.asarray(qs.reshape(1, 4, 7), jnp.float32))
    np.testing.assert_array_equal(np.asarray(env)[0], ref["env_free"])
    np.testing.assert_array_equal(np.asarray(slf)[0], ref["self_free"])
    # in batches of 3 configurations (one full, one partial): the same verdicts
    env3, slf3 = mjx_check.mjx_check_batch_jit(ms, jnp.asarray(qs.reshape(2, 2, 7), jnp.float32), batch_size=3)
    np.testing.assert_array_equal(np.asarray(env3).reshape(-1), ref["env_free"])
    np.testing.assert_array_equal(np.asarray(slf3).reshape(-1), ref["self_free"])


@pytest.mark.parametrize("batch_size", [None, 1, 3, 7, 50])
def test_map_configs_batches_match_one_vmap(batch_size):
    """The batched path (lax.map over batches, a partial last one included) gives the vmap's results in order."""
    import jax.numpy as jnp

    from socdiff_jax.check.mjx import map_configs

    qs = jnp.asarray(np.random.default_rng(0).normal(size=(7, 3)), jnp.float32)

    def fn(q):
        return q.sum(), q[0] > 0

    got_s, got_b = map_configs(fn, qs, batch_size)
    np.testing.assert_allclose(np.asarray(got_s), np.asarray(qs).sum(axis=1), rtol=1e-6)
    np.testing.assert_array_equal(np.asarray(got_b), np.asarray(qs)[:, 0] > 0)


@pytest.mark.parametrize("bad", [0, -2])
def test_map_configs_rejects_bad_batch(bad):
    import jax.numpy as jnp

    from socdiff_jax.check.mjx import map_configs

    with pytest.raises(ValueError, match="batch_size"):
        map_configs(lambda q: q, jnp.zeros((4, 2)), bad)
