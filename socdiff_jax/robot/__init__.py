"""The Panda: constants, kinematics, collision geometry and inverse kinematics."""
from socdiff_jax.robot import panda
from socdiff_jax.robot.kinematics import Robot, forward_kinematics, frame_pose, load_robot

__all__ = ["Robot", "forward_kinematics", "frame_pose", "load_robot", "panda"]
