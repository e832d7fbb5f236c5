"""experiments/guide_gradients.py: per-guide costs and gradient norms of one trajectory."""

import jax.numpy as jnp
import numpy as np
import script_module  # tests/script_module.py

from socdiff_jax import costs as costs_lib
from socdiff_jax import diffusion
from socdiff_jax.check.random_scenes import make_scene
from socdiff_jax.robot import geometry, panda
from socdiff_jax.robot.kinematics import load_robot

gg = script_module.load("experiments/guide_gradients.py")

IDQ = np.array([1.0, 0, 0, 0])


def test_far_box_is_free_and_a_box_on_the_path_pushes():
    robot = load_robot()
    boxes = geometry.link_boxes(robot)
    cfg = costs_lib.CostConfig.paper_default()
    traj = np.linspace(panda.NEUTRAL, panda.NEUTRAL + np.array([0.6, 0, 0, 0, 0, 0, 0]), 8)
    far = make_scene(cuboids=[(np.array([5.0, 5.0, 5.0]), np.full(3, 0.1), IDQ)])
    near = make_scene(cuboids=[(np.array([0.45, 0.1, 0.5]), np.full(3, 0.3), IDQ)])
    t_far = gg.guide_terms(traj, far, [1], cfg, robot, boxes)[1]
    assert np.all(t_far[0] == 0) and np.all(t_far[1] == 0) and t_far[2] == 0
    C, norms, total = gg.guide_terms(traj, near, [1, 228], cfg, robot, boxes)[1]
    assert C.sum() > 0 and np.all((norms > 0) == (C > 0)) and total > 0
    # the sum of the guides is the planner's J of the same trajectory
    obs = costs_lib.compact_obstacles(costs_lib.obstacle_aabbs(near))
    q = diffusion.unnormalize(diffusion.normalize(jnp.asarray(traj, jnp.float32)))
    J = costs_lib.sum_of_costs(q, obs, jnp.asarray(1, jnp.int32), cfg, robot, boxes)
    np.testing.assert_allclose(C.sum(), float(J), rtol=1e-5)
    # larger obstacle sides early in the chain (EDMP's expansions): more cost at t = 228 than at t = 1
    C228 = gg.guide_terms(traj, near, [228], cfg, robot, boxes)[228][0]
    assert C228.sum() > C.sum()
