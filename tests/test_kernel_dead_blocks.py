"""benchmarks/kernel_dead_blocks.py: the kernel's gradient iterations with no live pair, counted as the kernel lays
them out (blocks of 128 rows, slices of 16 columns, one iteration per guide)."""
import types

import jax.numpy as jnp
import numpy as np
from script_module import load

from socdiff_jax import costs, planner
from socdiff_jax.robot import geometry, kinematics, panda

kd = load("benchmarks/kernel_dead_blocks.py")


def _host():
    robot = kinematics.load_robot(jnp.float32)
    return types.SimpleNamespace(cfg=planner.PlannerConfig(), robot=robot, boxes=geometry.link_boxes(robot))


def _obstacles(lo, hi):
    return costs.ObstacleBoxes(lo=jnp.asarray(lo, jnp.float32), hi=jnp.asarray(hi, jnp.float32),
                               mask=jnp.ones(len(lo), bool))


def test_far_obstacles_leave_every_iteration_dead_and_an_engulfing_one_none():
    p = _host()
    trajs = jnp.asarray(np.tile(panda.NEUTRAL, (2, 8, 1)), jnp.float32)  # K = 2, H = 8
    # H = 8: IV 6 x 9 = 54 rows, SV 7 x 9 = 63 rows: one block each; 5 IV and 7 SV guides, one slice
    far = _obstacles([[50.0, 50.0, 50.0]], [[51.0, 51.0, 51.0]])
    dead, total = kd.dead_iterations(p, trajs, far, 1)
    assert total == 2 * (5 + 7) and dead == total
    around = _obstacles([[-3.0, -3.0, -3.0]], [[3.0, 3.0, 3.0]])
    dead, total = kd.dead_iterations(p, trajs, around, 1)
    assert total == 24 and dead == 0
    # 17 obstacles: two slices of 16 columns, the second holding the far box only (and 15 padded dead columns)
    mixed = _obstacles([[-3.0, -3.0, -3.0]] * 16 + [[50.0, 50.0, 50.0]], [[3.0, 3.0, 3.0]] * 16 + [[51.0, 51.0, 51.0]])
    dead, total = kd.dead_iterations(p, trajs, mixed, 1)
    assert total == 48 and dead == 24
