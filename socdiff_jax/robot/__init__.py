"""The Panda: constants, kinematics, collision geometry and inverse kinematics."""
from socdiff_jax.robot import panda
from socdiff_jax.robot.geometry import BOX_NAMES, LinkBoxes, box_aabbs, link_box_aabbs, link_box_poses, link_boxes
from socdiff_jax.robot.ik import (
    IKResult,
    ik_seeds,
    solve_ik,
    solve_ik_batch,
    solve_ik_batch_jit,
    solve_ik_from_seeds,
    solve_ik_from_seeds_jit,
    solve_ik_jit,
)
from socdiff_jax.robot.kinematics import Robot, forward_kinematics, frame_pose, load_robot

__all__ = [
    "BOX_NAMES",
    "IKResult",
    "LinkBoxes",
    "Robot",
    "box_aabbs",
    "forward_kinematics",
    "ik_seeds",
    "frame_pose",
    "link_box_aabbs",
    "link_box_poses",
    "link_boxes",
    "load_robot",
    "panda",
    "solve_ik",
    "solve_ik_batch",
    "solve_ik_batch_jit",
    "solve_ik_from_seeds",
    "solve_ik_from_seeds_jit",
    "solve_ik_jit",
]
