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
