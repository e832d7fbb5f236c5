"""Franka Panda constants: the one source of truth for limits, frames and names.

Values follow robofin / M-pi-nets (see README "Panda model"): the URDF in
``pybullet_data/franka_panda`` carries older joint limits, which we do not use.
"""
from __future__ import annotations

import os
import pathlib

import numpy as np

DOF = 7

#: Joint position limits (rad), shape (7, 2): lower, upper.
JOINT_LIMITS = np.array(
    [
        [-2.8973, 2.8973],
        [-1.7628, 1.7628],
        [-2.8973, 2.8973],
        [-3.0718, -0.0698],
        [-2.8973, 2.8973],
        [-0.0175, 3.7525],
        [-2.8973, 2.8973],
    ],
    dtype=np.float64,
)
#: Limits used to normalise joint angles to [-1, 1] (M-pi-nets: joint 6 = (0.05, 3.75)).
NORMALIZATION_LIMITS = JOINT_LIMITS.copy()
NORMALIZATION_LIMITS[5] = (0.05, 3.75)
#: Velocity limits (rad/s).
VELOCITY_LIMITS = np.array([2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61], dtype=np.float64)
#: Acceleration limits (rad/s^2).
ACCELERATION_LIMITS = np.array([15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0], dtype=np.float64)
#: M-pi-nets' neutral configuration (rad).
NEUTRAL = np.array([-0.01779, -0.76012, 0.01978, -2.34205, 0.02984, 1.54119, 0.75345], dtype=np.float64)
#: Each finger's opening (m); fingers are fixed, not actuated.
FINGER_OPENING = 0.025
#: Tolerance on joint limits for success (M-pi-nets).
JOINT_LIMIT_TOLERANCE = 1e-5

#: right_gripper = panda_link8 then xyz (0, 0, 0.1), rpy (0, 0, 3 pi / 4).
RIGHT_GRIPPER_XYZ = np.array([0.0, 0.0, 0.1])
RIGHT_GRIPPER_RPY = np.array([0.0, 0.0, 2.35619449])

ARM_LINKS = tuple(f"panda_link{i}" for i in range(8))  # link0 .. link7
#: Every frame that forward kinematics returns, in this order.
FRAME_NAMES = (
    "panda_link0",
    "panda_link1",
    "panda_link2",
    "panda_link3",
    "panda_link4",
    "panda_link5",
    "panda_link6",
    "panda_link7",
    "panda_link8",
    "panda_hand",
    "panda_leftfinger",
    "panda_rightfinger",
    "panda_grasptarget",
    "right_gripper",
)
FRAME_INDEX = {name: i for i, name in enumerate(FRAME_NAMES)}
#: Links with collision meshes (link8 and the frames after it have none).
COLLISION_LINKS = (
    "panda_link0",
    "panda_link1",
    "panda_link2",
    "panda_link3",
    "panda_link4",
    "panda_link5",
    "panda_link6",
    "panda_link7",
    "panda_hand",
    "panda_leftfinger",
    "panda_rightfinger",
)


def pybullet_panda_dir() -> pathlib.Path:
    """Folder of pybullet_data's Franka Panda (URDF and collision OBJ meshes).

    ``SOCDIFF_PANDA_DIR`` overrides it with a copy of that folder (used on machines where
    only the URDF and collision meshes travel, not the 100 MB pybullet wheel).
    """
    override = os.environ.get("SOCDIFF_PANDA_DIR")
    if override:
        path = pathlib.Path(override)
        if not (path / "panda.urdf").is_file():
            raise RuntimeError(f"SOCDIFF_PANDA_DIR={override} holds no panda.urdf")
        return path
    try:
        import pybullet_data
    except ImportError as exc:  # pragma: no cover - pybullet is a hard dependency
        raise RuntimeError(
            "pybullet_data is not installed: `pip install pybullet==3.2.7` ships the Panda URDF"
        ) from exc
    path = pathlib.Path(pybullet_data.getDataPath()) / "franka_panda"
    if not (path / "panda.urdf").is_file():
        raise RuntimeError(f"no panda.urdf under {path}")
    return path


def urdf_path() -> pathlib.Path:
    """Path of the Panda URDF this project builds every model from."""
    return pybullet_panda_dir() / "panda.urdf"


def collision_mesh_path(link: str) -> pathlib.Path:
    """Collision OBJ of a link name ('panda_link3', 'panda_hand', 'panda_leftfinger', ...)."""
    short = link.replace("panda_", "")
    if short in ("leftfinger", "rightfinger"):
        short = "finger"
    path = pybullet_panda_dir() / "meshes" / "collision" / f"{short}.obj"
    if not path.is_file():
        raise FileNotFoundError(path)
    return path
