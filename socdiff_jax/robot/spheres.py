"""A conservative sphere model of the Panda, fitted to the collision meshes' convex hulls.

Every point of every link's collision hull (the surface MuJoCo and pybullet collide)
lies inside at least one sphere of that link: the hull faces are subdivided to edges of
at most `FIT_EDGE_M`, the spheres are fitted to cover every subdivision vertex, and each
radius is inflated by FIT_EDGE_M / sqrt(3) (a point of a triangle with edges <= e lies
within e / sqrt(3) of one of its vertices) plus `EXTRA_MARGIN_M`.

Self-collision sphere pairs: spheres on link pairs that the mesh check tests (see
`socdiff_jax.check.mujoco_model.EXCLUDED_SELF_PAIRS`); `socdiff_jax.check.spheres_check`
prunes the pairs that overlap while the meshes are apart.
"""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from socdiff_jax import transforms
from socdiff_jax.robot import kinematics, panda

#: Spheres per link (66 in all); link0 spheres only serve self-collision.
SPHERES_PER_LINK = {
    "panda_link0": 4,
    "panda_link1": 7,
    "panda_link2": 7,
    "panda_link3": 7,
    "panda_link4": 7,
    "panda_link5": 10,
    "panda_link6": 7,
    "panda_link7": 5,
    "panda_hand": 8,
    "panda_leftfinger": 2,
    "panda_rightfinger": 2,
}
FIT_EDGE_M = 0.006
EXTRA_MARGIN_M = 0.001


@struct.dataclass
class SphereModel:
    """Spheres rigidly attached to robot frames.

    Attributes:
      center: (S, 3) centres in their frame's coordinates (m).
      radius: (S,) radii (m).
      frame: static (S,) index into panda.FRAME_NAMES of each sphere's frame.
      self_pairs: static (M, 2) sphere index pairs tested for self-collision.
      env: static (S,) bool, whether a sphere is tested against obstacles (not link0).
    """

    center: jax.Array
    radius: jax.Array
    frame: tuple = struct.field(pytree_node=False)
    self_pairs: tuple = struct.field(pytree_node=False)
    env: tuple = struct.field(pytree_node=False)

    @property
    def num_spheres(self) -> int:
        return len(self.frame)


def link_hull_points(link: str, max_edge: float = FIT_EDGE_M) -> tuple[np.ndarray, np.ndarray]:
    """Subdivided convex hull of a link's collision mesh, in the link frame: (V, 3) vertices, hull vertices."""
    import trimesh

    mesh = trimesh.load(str(panda.collision_mesh_path(link)), force="mesh")
    verts = np.asarray(mesh.vertices, dtype=np.float64)
    if link == "panda_rightfinger":  # URDF collision origin rpy (0, 0, pi)
        verts = verts @ transforms.rpy_to_rotmat(np.array([0.0, 0.0, np.pi])).T
    hull = trimesh.convex.convex_hull(verts)
    v, _ = trimesh.remesh.subdivide_to_size(hull.vertices, hull.faces, max_edge=max_edge)
    return np.asarray(v), np.asarray(hull.vertices)


def _ball_center(points: np.ndarray, iters: int = 60) -> np.ndarray:
    """Approximate centre of the minimum enclosing ball (Badoiu-Clarkson iterations)."""
    c = points.mean(axis=0)
    for i in range(1, iters + 1):
        far = points[np.argmax(np.sum((points - c) ** 2, axis=1))]
        c = c + (far - c) / (i + 1)
    return c


def fit_spheres(points: np.ndarray, k: int, seed: int = 0, rounds: int = 30) -> tuple[np.ndarray, np.ndarray]:
    """k spheres covering every point (P, 3): a k-center fit (minimise the largest radius).

    k-means++ start, then Lloyd-style minimax rounds (assign to the nearest centre, move
    each centre to its cluster's enclosing-ball centre), then shrink-only passes that hand
    each point to the sphere it is deepest inside. A radius is always its farthest
    member's distance, so every point is covered by construction.
    """
    from scipy.cluster.vq import kmeans2

    rng = np.random.default_rng(seed)
    sub = points[rng.permutation(len(points))[:3000]] if len(points) > 3000 else points
    centers, _ = kmeans2(sub, k, seed=rng, minit="++")
    best = (np.inf, centers)
    for _ in range(rounds):
        labels = np.argmin(np.linalg.norm(sub[:, None] - centers[None], axis=-1), axis=1)
        centers = np.stack([_ball_center(sub[labels == j]) if np.any(labels == j) else centers[j] for j in range(k)])
        d = np.linalg.norm(sub[:, None] - centers[None], axis=-1)
        worst = float(np.max(np.min(d, axis=1)))
        if worst < best[0]:
            best = (worst, centers.copy())
    centers = best[1]
    d = np.linalg.norm(points[:, None] - centers[None], axis=-1)  # every point from here on
    labels = np.argmin(d, axis=1)
    radii = np.array([d[labels == j, j].max() if np.any(labels == j) else 0.0 for j in range(k)])
    for _ in range(5):  # shrink-only: d[p, new] - r_new <= d[p, old] - r_old <= 0
        labels = np.argmin(d - radii[None], axis=1)
        radii = np.array([d[labels == j, j].max() if np.any(labels == j) else 0.0 for j in range(k)])
    keep = radii > 0
    return centers[keep], radii[keep]


def _cache_path():
    import hashlib
    import os
    import pathlib

    key = repr((SPHERES_PER_LINK, FIT_EDGE_M, EXTRA_MARGIN_M, _FIT_VERSION)).encode()
    root = pathlib.Path(os.environ.get("SOCDIFF_CACHE", pathlib.Path.home() / ".cache" / "socdiff_jax"))
    return root / f"panda_spheres_{hashlib.sha1(key).hexdigest()[:12]}.npz"


_FIT_VERSION = 2


@functools.lru_cache(maxsize=1)
def _fitted() -> tuple[np.ndarray, np.ndarray, tuple]:
    """Fitted (centers (S, 3), radii (S,), frames (S,)), cached on disk (the fit takes ~20 s)."""
    path = _cache_path()
    try:
        z = np.load(path)
        return z["center"], z["radius"], tuple(int(f) for f in z["frame"])
    except (OSError, KeyError, ValueError):
        pass
    out = _fit_all()
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".{np.random.randint(1 << 30)}.tmp.npz")
        np.savez(tmp, center=out[0], radius=out[1], frame=np.asarray(out[2]))
        tmp.replace(path)
    except OSError:
        pass  # read-only home: refit next time
    return out


def _fit_all() -> tuple[np.ndarray, np.ndarray, tuple]:
    centers, radii, frames = [], [], []
    margin = FIT_EDGE_M / np.sqrt(3.0) + EXTRA_MARGIN_M
    for link, k in SPHERES_PER_LINK.items():
        pts, _ = link_hull_points(link)
        c, r = fit_spheres(pts, k)
        centers.append(c)
        radii.append(r + margin)
        frames += [panda.FRAME_INDEX[link]] * len(r)
    return np.concatenate(centers), np.concatenate(radii), tuple(frames)


def candidate_self_pairs(frames: tuple) -> tuple:
    """Sphere pairs on link pairs the mesh self-check tests (M-pi-nets filter)."""
    from socdiff_jax.check.mujoco_model import EXCLUDED_SELF_PAIRS

    excluded = {frozenset(p) for p in EXCLUDED_SELF_PAIRS}
    names = [panda.FRAME_NAMES[f] for f in frames]
    pairs = []
    for i in range(len(frames)):
        for j in range(i + 1, len(frames)):
            if names[i] != names[j] and frozenset((names[i], names[j])) not in excluded:
                pairs.append((i, j))
    return tuple(pairs)


def panda_spheres(self_pairs: tuple | None = None) -> SphereModel:
    """The fitted Panda sphere model (numpy leaves); self_pairs default: the pruned safe list."""
    center, radius, frames = _fitted()
    if self_pairs is None:
        from socdiff_jax.check.spheres_check import pruned_self_pairs

        self_pairs = pruned_self_pairs()
    env = tuple(panda.FRAME_NAMES[f] != "panda_link0" for f in frames)
    return SphereModel(center=center.copy(), radius=radius.copy(), frame=frames, self_pairs=tuple(self_pairs),
                       env=env)


def sphere_centers(robot: kinematics.Robot, spheres: SphereModel, q: jax.Array) -> jax.Array:
    """World centres (S, 3) of the spheres for one configuration (7,)."""
    T = kinematics.forward_kinematics(robot, q)[jnp.asarray(spheres.frame)]  # (S, 4, 4)
    c = jnp.asarray(spheres.center, T.dtype)
    return transforms.small_matvec(T[:, :3, :3], c) + T[:, :3, 3]
