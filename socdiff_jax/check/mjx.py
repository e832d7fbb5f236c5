"""MJX (MuJoCo in JAX) batch mesh checking of K candidates x H waypoints, for the GPU.

MJX collides convex meshes pairwise with no broad phase, so its cost grows with hull
vertex counts: use the simplified hulls (`mujoco_model.SIMPLIFIED_MAXHULLVERT`).
MJX has no cylinder-mesh collider, so scene cylinders become convex prisms with
`CYLINDER_SIDES` sides circumscribing the cylinder (conservative by at most
r (1 / cos(pi / n) - 1), 1.2% of the radius at n = 20).
The library functions are pure; `mjx_check_batch_jit` is the jitted entry point.
"""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct
from mujoco import mjx

from socdiff_jax.check import mujoco_model
from socdiff_jax.robot import panda

CYLINDER_SIDES = 20  # MJX warns about coplanar faces of more than 20 vertices
#: Dummy obstacles used to pad a scene to fixed counts sit here, far from the robot.
_FAR = np.array([0.0, 0.0, -100.0])


def _prism(radius: float, height: float, sides: int = CYLINDER_SIDES) -> np.ndarray:
    """Vertices (2 sides, 3) of a prism circumscribing a z-axis cylinder."""
    R = radius / np.cos(np.pi / sides)
    a = 2 * np.pi * (np.arange(sides) + 0.5) / sides
    ring = np.stack([R * np.cos(a), R * np.sin(a)], axis=1)
    return np.concatenate([np.c_[ring, np.full(sides, -height / 2)], np.c_[ring, np.full(sides, height / 2)]])


def build_mjx_spec(scene=None, *, simplified: bool = True, pad_cuboids: int | None = None,
                   pad_cylinders: int | None = None, self_pairs: str = "mpinets") -> mujoco.MjSpec:
    """MjSpec for MJX: cylinders as prisms; optional padding so that scenes share one compile.

    self_pairs: as `mujoco_model.build_spec` ("touching" skips the pairs never seen touching: fewer
    collision functions to compile and run).
    """
    from socdiff_jax.check.mujoco_model import OBSTACLE_BIT, obstacle_arrays

    spec = mujoco_model.build_spec(None, simplified=simplified, self_pairs=self_pairs)
    obs = obstacle_arrays(scene)
    cuboids = list(obs["cuboids"])
    cylinders = list(obs["cylinders"])
    if pad_cuboids is not None:
        assert len(cuboids) <= pad_cuboids, (len(cuboids), pad_cuboids)
        cuboids += [(_FAR, np.full(3, 0.01), np.array([1.0, 0, 0, 0]))] * (pad_cuboids - len(cuboids))
    if pad_cylinders is not None:
        assert len(cylinders) <= pad_cylinders, (len(cylinders), pad_cylinders)
        cylinders += [(_FAR, 0.01, 0.01, np.array([1.0, 0, 0, 0]))] * (pad_cylinders - len(cylinders))
    world = spec.worldbody
    for i, (c, d, q) in enumerate(cuboids):
        world.add_geom(name=f"cuboid{i}", type=mujoco.mjtGeom.mjGEOM_BOX, size=d / 2, pos=c, quat=q,
                       contype=OBSTACLE_BIT, conaffinity=0, margin=0.0, gap=0.0)
    for i, (c, r, h, q) in enumerate(cylinders):
        # Unit prism mesh scaled per cylinder keeps one mesh asset per cylinder simple and exact.
        mesh = spec.add_mesh(name=f"cylinder_prism{i}")
        mesh.uservert = _prism(r, h).reshape(-1).tolist()
        world.add_geom(name=f"cylinder{i}", type=mujoco.mjtGeom.mjGEOM_MESH, meshname=mesh.name, pos=c, quat=q,
                       contype=OBSTACLE_BIT, conaffinity=0, margin=0.0, gap=0.0)
    return spec


@struct.dataclass
class MjxScene:
    """An MJX model of robot + scene and which geoms are obstacles.

    Attributes:
      model: mjx.Model.
      is_obstacle: (G,) bool per geom (world-body geoms).
    """

    model: mjx.Model
    is_obstacle: jax.Array


def make_mjx_scene(scene=None, *, simplified: bool = True, pad_cuboids: int | None = None,
                   pad_cylinders: int | None = None, device=None, self_pairs: str = "mpinets") -> MjxScene:
    """Build and upload the MJX model of a scene (None: self-collision only)."""
    m = build_mjx_spec(scene, simplified=simplified, pad_cuboids=pad_cuboids, pad_cylinders=pad_cylinders,
                       self_pairs=self_pairs).compile()
    return MjxScene(model=mjx.put_model(m, device=device), is_obstacle=jnp.asarray(m.geom_bodyid == 0))


def check_config(ms: MjxScene, q: jax.Array) -> tuple[jax.Array, jax.Array]:
    """One configuration (7,) -> (env_free (), self_free ()) bools (penetration dist < 0)."""
    assert q.shape == (panda.DOF,), q.shape
    d = mjx.make_data(ms.model)
    d = d.replace(qpos=q.astype(d.qpos.dtype))
    d = mjx.kinematics(ms.model, d)
    d = mjx.collision(ms.model, d)
    c = d._impl.contact if hasattr(d, "_impl") and hasattr(d._impl, "contact") else d.contact
    pen = c.dist < 0.0
    env = ms.is_obstacle[c.geom[:, 0]] | ms.is_obstacle[c.geom[:, 1]]
    return ~jnp.any(pen & env), ~jnp.any(pen & ~env)


def map_configs(fn, qs: jax.Array, batch_size: int | None = None):
    """fn over the rows of qs (N, D): one vmap when batch_size is None or >= N, else lax.map over batches
    of batch_size rows (vmapped inside; a last partial batch included), so that peak memory scales with
    batch_size instead of N. Same results either way."""
    if batch_size is not None and batch_size < 1:
        raise ValueError(f"batch_size must be a positive int or None, got {batch_size!r}")
    if batch_size is None or batch_size >= qs.shape[0]:
        return jax.vmap(fn)(qs)
    return jax.lax.map(fn, qs, batch_size=batch_size)


def mjx_check_batch(ms: MjxScene, qs: jax.Array, batch_size: int | None = None) -> tuple[jax.Array, jax.Array]:
    """Trajectories (K, H, 7) -> env_free (K, H), self_free (K, H); vmapped once over K*H configurations,
    or over batches of batch_size of them in sequence (full hulls at 500 x 50 need more than an H100's
    80 GB in one batch: benchmarks/results/bench_check_mjx_h100_s11_full_oom_20261221.log)."""
    K, H, D = qs.shape
    assert D == panda.DOF, qs.shape
    with jax.named_scope("check"):
        env, slf = map_configs(functools.partial(check_config, ms), qs.reshape(K * H, D), batch_size)
    return env.reshape(K, H), slf.reshape(K, H)


#: Jitted entry: the MjxScene is an argument, so scenes of one padded size share a compile; batch_size is static.
mjx_check_batch_jit = jax.jit(mjx_check_batch, static_argnames=("batch_size",))
