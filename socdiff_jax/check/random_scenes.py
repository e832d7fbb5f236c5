"""Small random box/cylinder scenes for checker tests, benchmarks and cross-validation.

Not M-pi-nets scenes (those are `socdiff_jax.scene.generate`): obstacles are scattered
around the robot's workspace so that a fair share of random configurations collide.
"""
from __future__ import annotations

import numpy as np

from socdiff_jax.scene.types import MAX_CUBOIDS, MAX_CYLINDERS, Scene


def make_scene(cuboids=(), cylinders=()) -> Scene:
    """Padded numpy Scene from lists of (center, dims, quat) and (center, radius, height, quat)."""
    C, Y = MAX_CUBOIDS, MAX_CYLINDERS
    assert len(cuboids) <= C and len(cylinders) <= Y
    cc, cd, cq, cm = np.zeros((C, 3)), np.zeros((C, 3)), np.tile([1.0, 0, 0, 0], (C, 1)), np.zeros(C, bool)
    for i, (c, d, q) in enumerate(cuboids):
        cc[i], cd[i], cq[i], cm[i] = c, d, q, True
    yc, yr, yh = np.zeros((Y, 3)), np.zeros(Y), np.zeros(Y)
    yq, ym = np.tile([1.0, 0, 0, 0], (Y, 1)), np.zeros(Y, bool)
    for i, (c, r, h, q) in enumerate(cylinders):
        yc[i], yr[i], yh[i], yq[i], ym[i] = c, r, h, q, True
    return Scene(cuboid_center=cc, cuboid_dims=cd, cuboid_quat=cq, cuboid_mask=cm, cylinder_center=yc,
                 cylinder_radius=yr, cylinder_height=yh, cylinder_quat=yq, cylinder_mask=ym)


def random_quat(rng: np.random.Generator) -> np.ndarray:
    """Uniform random unit quaternion (w, x, y, z)."""
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def random_scene(rng: np.random.Generator, num_cuboids: int = 6, num_cylinders: int = 3) -> Scene:
    """Randomly posed boxes (sides 4-30 cm) and cylinders in a 1.6 m x 1.6 m x 1.2 m workspace."""
    def center():
        while True:
            c = rng.uniform([-0.8, -0.8, 0.0], [0.8, 0.8, 1.2])
            if np.linalg.norm(c[:2]) > 0.2:  # keep the base column clear
                return c
    cuboids = [(center(), rng.uniform(0.04, 0.3, 3), random_quat(rng)) for _ in range(num_cuboids)]
    cylinders = [(center(), rng.uniform(0.02, 0.12), rng.uniform(0.05, 0.4), random_quat(rng))
                 for _ in range(num_cylinders)]
    return make_scene(cuboids, cylinders)


def random_configs(rng: np.random.Generator, n: int) -> np.ndarray:
    """(n, 7) configurations uniform within the joint limits."""
    from socdiff_jax.robot import panda

    return rng.uniform(panda.JOINT_LIMITS[:, 0], panda.JOINT_LIMITS[:, 1], size=(n, panda.DOF))
