"""Forward kinematics of the Panda in JAX, built from the URDF.

The kinematic tree is read once in numpy (`load_robot`); `forward_kinematics` is a
pure function of one configuration (7,) -> every frame's pose (F, 4, 4), written for
one sample: callers vmap it.
"""
from __future__ import annotations

import functools
import xml.etree.ElementTree as ET

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from socdiff_jax import transforms
from socdiff_jax.robot import panda


@struct.dataclass
class Robot:
    """Kinematic tables of a serial-tree robot.

    Attributes:
      T_parent_origin: (F, 4, 4) fixed transform from each frame's parent frame to the
        frame's joint origin (identity-rotation joints add q about `axis` after it).
      axis: (F, 3) unit joint axis in the frame's own coordinates (zeros for fixed).
      joint_index: static, (F,) index into q of each frame's revolute joint, -1 if fixed.
      parent: static, (F,) parent frame index, -1 for the root.
      frame_names: static, (F,) names, `panda.FRAME_NAMES`.
    """

    T_parent_origin: jax.Array
    axis: jax.Array
    joint_index: tuple = struct.field(pytree_node=False)
    parent: tuple = struct.field(pytree_node=False)
    frame_names: tuple = struct.field(pytree_node=False)

    @property
    def num_frames(self) -> int:
        return len(self.frame_names)

    def frame(self, name: str) -> int:
        return self.frame_names.index(name)


def _origin(elem) -> np.ndarray:
    if elem is None:
        return np.eye(4)
    xyz = np.array([float(v) for v in elem.get("xyz", "0 0 0").split()])
    rpy = np.array([float(v) for v in elem.get("rpy", "0 0 0").split()])
    return transforms.make_transform(transforms.rpy_to_rotmat(rpy), xyz)


def parse_urdf_joints(path) -> dict:
    """child link name -> (parent, type, T_parent_origin (4,4), axis (3,), joint name)."""
    root = ET.parse(str(path)).getroot()
    joints = {}
    for j in root.findall("joint"):
        axis_elem = j.find("axis")
        axis = np.array([float(v) for v in axis_elem.get("xyz").split()]) if axis_elem is not None else np.zeros(3)
        joints[j.find("child").get("link")] = (
            j.find("parent").get("link"),
            j.get("type"),
            _origin(j.find("origin")),
            axis,
            j.get("name"),
        )
    return joints


def load_robot(dtype=jnp.float32) -> Robot:
    """The Panda's kinematic tables from pybullet_data's URDF, fingers at FINGER_OPENING."""
    # The cache key includes the x64 flag: a float64 Robot built while x64 was off holds
    # float32 arrays, and must not be served later inside `jax.enable_x64(True)`.
    return _load_robot(jnp.dtype(dtype), bool(jax.config.jax_enable_x64))


@functools.lru_cache(maxsize=8)
def _load_robot(dtype, x64: bool) -> Robot:
    joints = parse_urdf_joints(panda.urdf_path())
    names = panda.FRAME_NAMES
    T_list, axis_list, jidx, parent = [], [], [], []
    revolute = [f"panda_joint{i}" for i in range(1, 8)]
    for name in names:
        if name == "panda_link0":
            T, ax, ji, par = np.eye(4), np.zeros(3), -1, -1
        elif name == "right_gripper":
            T = transforms.make_transform(
                transforms.rpy_to_rotmat(panda.RIGHT_GRIPPER_RPY), panda.RIGHT_GRIPPER_XYZ
            )
            ax, ji, par = np.zeros(3), -1, names.index("panda_link8")
        else:
            pname, jtype, T, ax, jname = joints[name]
            par = names.index(pname)
            if jtype == "revolute":
                ji = revolute.index(jname)
            elif jtype == "prismatic":  # fingers: fixed at the opening
                T = T @ transforms.make_transform(np.eye(3), ax * panda.FINGER_OPENING)
                ax, ji = np.zeros(3), -1
            else:
                ax, ji = np.zeros(3), -1
        T_list.append(T)
        axis_list.append(ax)
        jidx.append(ji)
        parent.append(par)
    return Robot(
        T_parent_origin=jnp.asarray(np.stack(T_list), dtype=dtype),
        axis=jnp.asarray(np.stack(axis_list), dtype=dtype),
        joint_index=tuple(jidx),
        parent=tuple(parent),
        frame_names=tuple(names),
    )


def forward_kinematics(robot: Robot, q: jax.Array) -> jax.Array:
    """Every frame's world pose for one configuration.

    Args:
      robot: kinematic tables from `load_robot`.
      q: (D,) joint angles (rad).
    Returns:
      T_world_frame: (F, 4, 4), frames in `robot.frame_names` order.
    """
    assert q.shape == (7,), q.shape
    dtype = robot.T_parent_origin.dtype
    q = q.astype(dtype)
    frames = []
    for f in range(robot.num_frames):
        T = robot.T_parent_origin[f]
        j = robot.joint_index[f]
        if j >= 0:
            R = transforms.axis_angle_to_rotmat(robot.axis[f], q[j])
            T = transforms.small_mm(T, transforms.make_transform(R, jnp.zeros(3, dtype)))
        p = robot.parent[f]
        frames.append(T if p < 0 else transforms.small_mm(frames[p], T))
    return jnp.stack(frames)


def frame_pose(robot: Robot, q: jax.Array, name: str = "right_gripper") -> jax.Array:
    """(4, 4) world pose of one named frame for one configuration."""
    return forward_kinematics(robot, q)[robot.frame(name)]
