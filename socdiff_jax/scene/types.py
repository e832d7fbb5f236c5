"""Scene and Problem pytrees, padded to static shapes so that batches of problems vmap.

Shapes: C = MAX_CUBOIDS, Y = MAX_CYLINDERS, N = MAX_NEGATIVE_VOLUMES, D = 7 joints.
Padding entries have mask False and zero size; zero-volume primitives (a merged
cubby's removed shelf) are masked out when a Scene is built, so no consumer sees them.
"""
from __future__ import annotations

import jax
from flax import struct

MAX_CUBOIDS = 40
MAX_CYLINDERS = 40
MAX_NEGATIVE_VOLUMES = 8

SCENE_TYPES = ("tabletop", "cubby", "merged_cubby", "dresser")
PROBLEM_TYPES = ("task_oriented", "neutral_start", "neutral_goal")


@struct.dataclass
class Scene:
    """Obstacles of one scene (world frame, metres).

    Attributes:
      cuboid_center: (C, 3)
      cuboid_dims: (C, 3) full side lengths
      cuboid_quat: (C, 4) w, x, y, z
      cuboid_mask: (C,) bool, True for real obstacles
      cylinder_center: (Y, 3)
      cylinder_radius: (Y,)
      cylinder_height: (Y,) full height along the cylinder's local z
      cylinder_quat: (Y, 4) w, x, y, z
      cylinder_mask: (Y,) bool
    """

    cuboid_center: jax.Array
    cuboid_dims: jax.Array
    cuboid_quat: jax.Array
    cuboid_mask: jax.Array
    cylinder_center: jax.Array
    cylinder_radius: jax.Array
    cylinder_height: jax.Array
    cylinder_quat: jax.Array
    cylinder_mask: jax.Array


@struct.dataclass
class Volume:
    """An oriented box volume (target or negative volume).

    Attributes:
      center: (…, 3); dims: (…, 3) full sides; quat: (…, 4) w, x, y, z; mask: (…,) bool.
    """

    center: jax.Array
    dims: jax.Array
    quat: jax.Array
    mask: jax.Array


@struct.dataclass
class Problem:
    """One planning problem.

    Attributes:
      scene: the obstacles.
      start: (D,) start configuration (rad).
      goal_q: (D,) goal configuration (rad); meaningful where has_goal_q.
      has_goal_q: () bool.
      goal_position: (3,) right_gripper target position (m).
      goal_quat: (4,) right_gripper target orientation, w, x, y, z.
      target_volume: Volume with (3,) / (3,) / (4,) / () fields.
      negative_volumes: Volume with (N, 3) / (N, 3) / (N, 4) / (N,) fields.
      scene_type: () int32 index into SCENE_TYPES.
      problem_type: () int32 index into PROBLEM_TYPES.
    """

    scene: Scene
    start: jax.Array
    goal_q: jax.Array
    has_goal_q: jax.Array
    goal_position: jax.Array
    goal_quat: jax.Array
    target_volume: Volume
    negative_volumes: Volume
    scene_type: jax.Array
    problem_type: jax.Array
