"""What the viewer shows, as plain data: `build_view(spec, ...) -> ViewScene`.

Everything a browser (or a test) needs is computed here, with no viser import: the
obstacles as boxes and cylinders, the target / negative volumes, the Panda's collision
meshes (the ones the mesh checker collides, so what you see is what is checked) with
their world poses at every waypoint (numpy FK), every candidate's right_gripper path
coloured by its cost, and the U_t curve with the chosen guidance start step.
"""
from __future__ import annotations

import dataclasses
import functools
import xml.etree.ElementTree as ET

import numpy as np

from socdiff_jax import transforms
from socdiff_jax.robot import panda
from socdiff_jax.scene import io
from socdiff_jax.scene.io import ProblemSpec

#: RGB (0-255) of each kind of object; the browser test looks for some of them.
COLORS = {
    "cuboid": (150, 110, 70),
    "cylinder": (160, 90, 40),
    "target": (60, 200, 60),
    "negative": (220, 40, 40),
    "robot": (150, 155, 170),
    "hand": (70, 70, 80),
    "chosen_path": (230, 0, 230),
    "start_ghost": (65, 105, 225),
    "goal_ghost": (46, 139, 87),
}


@dataclasses.dataclass(frozen=True, eq=False)
class BoxPrim:
    """An oriented box, world frame.

    Attributes:
      name: scene-tree name; center: (3,) m; dims: (3,) full sides, m; quat_wxyz: (4,);
      color: RGB 0-255; opacity: 0..1.
    """

    name: str
    center: np.ndarray
    dims: np.ndarray
    quat_wxyz: np.ndarray
    color: tuple
    opacity: float = 1.0


@dataclasses.dataclass(frozen=True, eq=False)
class CylinderPrim:
    """A cylinder along its local z, world frame.

    Attributes:
      name; center: (3,); radius, height (full) in m; quat_wxyz: (4,); color RGB; opacity.
    """

    name: str
    center: np.ndarray
    radius: float
    height: float
    quat_wxyz: np.ndarray
    color: tuple
    opacity: float = 1.0


@dataclasses.dataclass(frozen=True, eq=False)
class LinkMesh:
    """One robot link's mesh and its world pose at every waypoint.

    Attributes:
      link: URDF link name; vertices: (V, 3) in the link frame, m; faces: (F, 3) int;
      color: RGB; T_world_link: (H, 4, 4), one pose per played waypoint.
    """

    link: str
    vertices: np.ndarray
    faces: np.ndarray
    color: tuple
    T_world_link: np.ndarray

    def world_vertices(self, step: int) -> np.ndarray:
        """(V, 3) vertices in the world frame at waypoint `step`."""
        T = self.T_world_link[step]
        return self.vertices @ T[:3, :3].T + T[:3, 3]


@dataclasses.dataclass(frozen=True, eq=False)
class PathPrim:
    """A polyline (an end-effector path).

    Attributes:
      name; points: (H, 3) m; color RGB; width in screen pixels; cost: J of its candidate (nan if none).
    """

    name: str
    points: np.ndarray
    color: tuple
    width: float
    cost: float = float("nan")


@dataclasses.dataclass(frozen=True, eq=False)
class ViewScene:
    """Everything the viewer draws.

    Attributes:
      title: one line naming the problem.
      boxes, cylinders: obstacle / volume primitives.
      links: the robot's LinkMesh list (poses over the H played waypoints).
      paths: candidates' gripper paths (chosen one last, drawn thicker).
      trajectory: (H, 7) the played trajectory, rad.
      costs: (K,) J of the candidates (empty when only a trajectory is given).
      chosen: index of the played candidate among the K (-1: none).
      u_curve: (T,) U_t, index t-1 (empty when unknown); start_step: guidance start (-1: unknown).
      summary: short lines for the side panel.
    """

    title: str
    boxes: list
    cylinders: list
    links: list
    paths: list
    trajectory: np.ndarray
    costs: np.ndarray
    chosen: int
    u_curve: np.ndarray
    start_step: int
    summary: list

    @property
    def num_steps(self) -> int:
        return int(self.trajectory.shape[0])


# ----------------------------------------------------------------------------- robot meshes


def _read_obj(path) -> tuple[np.ndarray, np.ndarray]:
    """(V, 3) vertices and (F, 3) triangle faces of an OBJ file (polygons fanned)."""
    verts, faces = [], []
    with open(path) as f:
        for line in f:
            if line.startswith("v "):
                verts.append([float(x) for x in line.split()[1:4]])
            elif line.startswith("f "):
                idx = [int(tok.split("/")[0]) for tok in line.split()[1:]]
                idx = [i - 1 if i > 0 else len(verts) + i for i in idx]  # OBJ: 1-based, negative = relative
                faces.extend([idx[0], idx[k], idx[k + 1]] for k in range(1, len(idx) - 1))
    return np.asarray(verts, np.float64).reshape(-1, 3), np.asarray(faces, np.int32).reshape(-1, 3)


@functools.lru_cache(maxsize=1)
def robot_meshes() -> dict:
    """link -> (vertices (V, 3) in the link frame, faces (F, 3)): the URDF collision meshes."""
    root = ET.parse(str(panda.urdf_path())).getroot()
    out = {}
    for link in root.findall("link"):
        name = link.get("name")
        if name not in panda.COLLISION_LINKS:
            continue
        col = link.find("collision")
        mesh = col.find("geometry/mesh") if col is not None else None
        if mesh is None:
            continue
        path = panda.pybullet_panda_dir() / mesh.get("filename").replace("package://", "")
        v, f = _read_obj(path)
        o = col.find("origin")
        xyz = np.array([float(x) for x in (o.get("xyz", "0 0 0") if o is not None else "0 0 0").split()])
        rpy = np.array([float(x) for x in (o.get("rpy", "0 0 0") if o is not None else "0 0 0").split()])
        scale = mesh.get("scale")
        if scale:
            v = v * np.array([float(x) for x in scale.split()])
        # Bake the collision origin into the vertices: the viewer then poses the link frame only.
        v = v @ transforms.rpy_to_rotmat(rpy).T + xyz
        out[name] = (v, f)
    return out


def link_poses(trajectory: np.ndarray) -> dict:
    """link -> T_world_link (H, 4, 4) over a trajectory (H, 7) (numpy FK)."""
    T = io.forward_kinematics_np(np.asarray(trajectory, np.float64))
    return {name: T[:, panda.FRAME_INDEX[name]] for name in panda.COLLISION_LINKS}


# ----------------------------------------------------------------------------- colours


def cost_colors(costs: np.ndarray) -> np.ndarray:
    """(K,) costs -> (K, 3) RGB 0-255, by rank: lowest green, highest red (ties share a colour)."""
    import matplotlib

    c = np.asarray(costs, np.float64)
    K = c.shape[0]
    finite = np.where(np.isfinite(c), c, np.inf)
    # Costs span decades (0 for clear candidates, 1e-3 m^3 for deep ones): rank, not value.
    ranks = np.searchsorted(np.unique(finite), finite).astype(np.float64)
    frac = ranks / max(ranks.max(), 1.0)
    rgba = matplotlib.colormaps["RdYlGn_r"](frac if K else np.zeros(0))
    return np.round(np.asarray(rgba)[:, :3] * 255).astype(np.uint8).reshape(K, 3)


# ----------------------------------------------------------------------------- the scene


def build_view(spec: ProblemSpec, trajectory: np.ndarray | None = None, *, candidates: np.ndarray | None = None,
               costs: np.ndarray | None = None, chosen: int = -1, u_curve: np.ndarray | None = None,
               start_step: int = -1, title: str | None = None, summary: list | None = None) -> ViewScene:
    """The viewer's scene for a problem, a trajectory (H, 7) and optionally K candidates (K, H, 7) with costs (K,).

    With no trajectory the robot rests at the start; with candidates and no trajectory the
    chosen one (default: lowest cost) is played.
    """
    if candidates is not None:
        candidates = np.asarray(candidates, np.float64)
        assert candidates.ndim == 3 and candidates.shape[2] == 7, candidates.shape
        K = candidates.shape[0]
        costs = np.full(K, np.nan) if costs is None else np.asarray(costs, np.float64)
        assert costs.shape == (K,), (costs.shape, K)
        if chosen < 0:
            chosen = int(np.argmin(np.where(np.isfinite(costs), costs, np.inf)))
        if trajectory is None:
            trajectory = candidates[chosen]
    else:
        costs = np.zeros(0) if costs is None else np.asarray(costs, np.float64)
    if trajectory is None:
        trajectory = np.asarray(spec.start, np.float64)[None]
    trajectory = np.asarray(trajectory, np.float64)
    assert trajectory.ndim == 2 and trajectory.shape[1] == 7, trajectory.shape

    ob = io.filtered_obstacles(spec)
    boxes = [BoxPrim(f"/obstacles/cuboid{i}", np.asarray(c), np.asarray(d), np.asarray(q), COLORS["cuboid"])
             for i, (c, d, q) in enumerate(zip(ob["cuboid_centers"], ob["cuboid_dims"], ob["cuboid_quats"]))]
    cylinders = [CylinderPrim(f"/obstacles/cylinder{i}", np.asarray(c), float(r), float(h), np.asarray(q),
                              COLORS["cylinder"])
                 for i, (c, r, h, q) in enumerate(zip(ob["cylinder_centers"], ob["cylinder_radii"],
                                                      ob["cylinder_heights"], ob["cylinder_quats"]))]
    tv = spec.target_volume
    boxes.append(BoxPrim("/volumes/target", np.asarray(tv.center), np.asarray(tv.dims), np.asarray(tv.quat_wxyz),
                         COLORS["target"], 0.35))
    for i, b in enumerate(spec.negative_volumes):
        boxes.append(BoxPrim(f"/volumes/negative{i}", np.asarray(b.center), np.asarray(b.dims),
                             np.asarray(b.quat_wxyz), COLORS["negative"], 0.15))

    meshes, poses = robot_meshes(), link_poses(trajectory)
    links = [LinkMesh(name, v, f, COLORS["hand"] if name in ("panda_hand", "panda_leftfinger", "panda_rightfinger")
                      else COLORS["robot"], poses[name]) for name, (v, f) in meshes.items()]

    ee = panda.FRAME_INDEX["right_gripper"]
    paths = []
    if candidates is not None:
        colors = cost_colors(costs)
        P = io.forward_kinematics_np(candidates.reshape(-1, 7))[:, ee, :3, 3].reshape(K, -1, 3)
        # A diverged (NaN) candidate has no path to draw.
        paths = [PathPrim(f"/candidates/k{k:03d}", P[k], tuple(int(x) for x in colors[k]), 2.0, float(costs[k]))
                 for k in range(K) if k != chosen and np.all(np.isfinite(P[k]))]
    played = io.forward_kinematics_np(trajectory)[:, ee, :3, 3]
    paths.append(PathPrim("/chosen/path", played, COLORS["chosen_path"], 5.0,
                          float(costs[chosen]) if 0 <= chosen < costs.shape[0] else float("nan")))
    u = np.zeros(0) if u_curve is None else np.asarray(u_curve, np.float64).reshape(-1)
    return ViewScene(
        title=title or f"{spec.scene_type} / {spec.problem_type}", boxes=boxes, cylinders=cylinders, links=links,
        paths=paths, trajectory=trajectory, costs=costs, chosen=int(chosen), u_curve=u, start_step=int(start_step),
        summary=list(summary or []))
