"""M-pi-nets-style scene and problem generators: tabletop, cubby, merged cubby, dresser.

Every range follows /work/shared/reference/mpinets_benchmark.md. The code is in three
layers, each testable on its own:

1. Geometry samplers (`sample_tabletop`, `sample_cubby`, `sample_dresser`), pure numpy,
   return a `SceneGeometry`: obstacles, support volumes (pockets / drawer interiors)
   and the sampled parameters.
2. Pose samplers (`sample_tabletop_poses`, `sample_pocket_poses`, `sample_drawer_poses`):
   (N, 4, 4) right_gripper target poses with each family's orientation rule.
3. `generate_problem` turns poses into collision-free configurations through a pluggable
   `ik_fn` and `config_valid`, and builds a `ProblemSpec`.

Pluggable callables:
  ik_fn(T_world_target (N, 4, 4), rng) -> (q (N, S, 7), success (N, S) bool); default
    `socdiff_jax.robot.ik.solve_ik_batch_jit` (LM over 64 seeds per pose).
  config_valid(scene: Scene, qs (M, 7)) -> (M,) bool, env-free, self-free, within
    limits; default `socdiff_jax.check.MeshChecker(scene).configs_valid` (MuJoCo meshes).
"""
from __future__ import annotations

import dataclasses
import functools
from typing import Callable, Sequence

import numpy as np

from socdiff_jax import transforms
from socdiff_jax.robot import panda
from socdiff_jax.scene import io
from socdiff_jax.scene.io import Box, ProblemSpec
from socdiff_jax.scene.types import MAX_CUBOIDS, MAX_CYLINDERS, MAX_NEGATIVE_VOLUMES, PROBLEM_TYPES, SCENE_TYPES

IDENTITY_QUAT = np.array([1.0, 0.0, 0.0, 0.0])
#: Shoulder (panda_joint2) height; poses farther than REACH_LIMIT from it are unreachable.
SHOULDER = np.array([0.0, 0.0, 0.333])
REACH_LIMIT = 1.0
#: Poses tried per IK call, and IK solutions per pose that are collision-checked.
POSES_PER_BATCH = 8
SOLUTIONS_PER_POSE = 8
NEUTRAL_BATCH = 16
# Batch path (`generate_scene_problems`, many problems per scene):
#: Poses per batched IK call, per family (fixed, so the jitted solver compiles once per
#: shape), and LM seeds per pose: measured on CPU, 128 poses x 16 seeds yields ~6x more
#: collision-free task configurations per IK second than 64 x 64 (16 seeds find nearly as
#: many per pose). 64 poses give pockets and tables ample pools for 32 problems; drawers,
#: where few solutions are collision-free, need more.
SCENE_MAX_POSES = {"tabletop": 64, "cubby": 64, "merged_cubby": 64, "dresser": 128}
BATCH_IK_SEEDS = 16
#: Neutral candidates checked per scene (alongside the task candidates, in the same call).
SCENE_NEUTRALS = 16
#: Distinct task configurations per pose kept in the pool (the first valid in solver rank).
POOL_PER_POSE = 1


def radius_sample(rng: np.random.Generator, center: float, radius: float) -> float:
    """U(center - radius, center + radius) (M-pi-nets' `r(c, d)`)."""
    return float(rng.uniform(center - radius, center + radius))


def yaw_quat(yaw: float) -> np.ndarray:
    """(4,) wxyz quaternion of a rotation by `yaw` about world z."""
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def yaw_rotmat(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclasses.dataclass(frozen=True, eq=False)
class SceneGeometry:
    """Obstacles and support volumes of one sampled scene (world frame).

    Attributes:
      scene_type: one of SCENE_TYPES.
      cuboid_centers (n, 3), cuboid_dims (n, 3), cuboid_quats (n, 4): obstacles, no
        zero-volume entries.
      cylinder_centers (m, 3), cylinder_radii (m,), cylinder_heights (m,), cylinder_quats (m, 4).
      support_volumes: tuple of Box, the pockets / drawer interiors where task poses are
        sampled (empty for tabletop, whose task surfaces are in params["task_tables"]).
      params: the sampled parameters (for tests and for pose samplers).
    """

    scene_type: str
    cuboid_centers: np.ndarray
    cuboid_dims: np.ndarray
    cuboid_quats: np.ndarray
    cylinder_centers: np.ndarray
    cylinder_radii: np.ndarray
    cylinder_heights: np.ndarray
    cylinder_quats: np.ndarray
    support_volumes: tuple
    params: dict


def _geometry(scene_type, cuboids, cylinders, supports, params) -> SceneGeometry:
    """cuboids: list of (center, dims, quat); cylinders: list of (center, r, h, quat)."""
    cub = [c for c in cuboids if np.all(np.asarray(c[1]) > 0)]  # drop zero-thickness boards
    cyl = [c for c in cylinders if c[1] > 0 and c[2] > 0]
    assert len(cub) <= MAX_CUBOIDS and len(cyl) <= MAX_CYLINDERS, (len(cub), len(cyl))
    f = lambda xs, k, shape: np.array([x[k] for x in xs], dtype=np.float64).reshape(shape)  # noqa: E731
    return SceneGeometry(
        scene_type=scene_type,
        cuboid_centers=f(cub, 0, (-1, 3)),
        cuboid_dims=f(cub, 1, (-1, 3)),
        cuboid_quats=f(cub, 2, (-1, 4)),
        cylinder_centers=f(cyl, 0, (-1, 3)),
        cylinder_radii=f(cyl, 1, (-1,)),
        cylinder_heights=f(cyl, 2, (-1,)),
        cylinder_quats=f(cyl, 3, (-1, 4)),
        support_volumes=tuple(supports),
        params=params,
    )


def points_in_box(points: np.ndarray, box: Box, tol: float = 0.0) -> np.ndarray:
    """(N, 3) world points -> (N,) bool, inside the oriented box grown by `tol`."""
    R = transforms.quat_to_rotmat(np.asarray(box.quat_wxyz, dtype=np.float64))
    local = (np.asarray(points, dtype=np.float64) - box.center) @ R
    return np.all(np.abs(local) <= box.dims / 2 + tol, axis=-1)


def sample_in_box(rng: np.random.Generator, box: Box, n: int) -> np.ndarray:
    """(n, 3) points uniform in an oriented box."""
    R = transforms.quat_to_rotmat(np.asarray(box.quat_wxyz, dtype=np.float64))
    local = rng.uniform(-0.5, 0.5, size=(n, 3)) * box.dims
    return box.center + local @ R.T


# ----------------------------------------------------------------------------- tabletop


def _rect_sdf_xy(p: np.ndarray, center: np.ndarray, half: np.ndarray, yaw: float) -> np.ndarray:
    """Signed distance in the xy plane from points (N, 2) to a yawed rectangle."""
    d = (p - center[:2]) @ yaw_rotmat(yaw)[:2, :2]
    q = np.abs(d) - half[:2]
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=-1)
    return outside + np.minimum(np.max(q, axis=-1), 0.0)


def _object_sdf_xy(p: np.ndarray, obj: dict) -> np.ndarray:
    if obj["kind"] == "cylinder":
        return np.linalg.norm(p - obj["center"][:2], axis=-1) - obj["radius"]
    return _rect_sdf_xy(p, obj["center"], obj["dims"] / 2, obj["yaw"])


def _sample_table_points(rng, tables: Sequence[dict], n: int) -> np.ndarray:
    """(n, 2) xy points on the task tables, table chosen with probability ∝ area."""
    areas = np.array([(t["x"][1] - t["x"][0]) * (t["y"][1] - t["y"][0]) for t in tables])
    which = rng.choice(len(tables), size=n, p=areas / areas.sum())
    lo = np.array([[t["x"][0], t["y"][0]] for t in tables])[which]
    hi = np.array([[t["x"][1], t["y"][1]] for t in tables])[which]
    return rng.uniform(lo, hi)


def _table_cuboid(x, y, z_top):
    return (
        np.array([(x[0] + x[1]) / 2, (y[0] + y[1]) / 2, (z_top - 0.02) / 2]),
        np.array([x[1] - x[0], y[1] - y[0], z_top + 0.02]),
        IDENTITY_QUAT.copy(),
    )


def sample_tabletop(rng: np.random.Generator) -> SceneGeometry:
    """A tabletop scene: front (and maybe side) table, mount table, 3..14 objects."""
    h = float(rng.uniform(0.0, 0.4)) if rng.random() < 0.65 else 0.0
    fx = (float(rng.uniform(0.275, 0.375)), float(rng.uniform(1.275, 1.375)))
    y_max = float(rng.uniform(1.5, 1.65))
    side = bool(rng.random() < 0.5)
    y_min = float(rng.uniform(-1.0, -0.75)) if side else float(rng.uniform(-0.75, -0.55))
    front_frac = float(rng.uniform(0.55, 0.65))
    y_split = y_min + front_frac * (y_max - y_min)
    task_tables = [{"x": fx, "y": (y_min, y_split)}]
    clear_tables = [{"x": fx, "y": (y_split, y_max)}]
    params = dict(
        table_height=h, front_x=fx, front_y=(y_min, y_max), front_task_fraction=front_frac, has_side_table=side
    )
    if side:
        side_y_max = float(rng.uniform(-0.325, -0.275))
        side_len = float(rng.uniform(0.0, 1.375))
        sx = (fx[0] - side_len, fx[0])
        side_frac = float(rng.uniform(0.55, 0.65))
        x_split = sx[1] - side_frac * (sx[1] - sx[0])
        # The task part is the one nearest the front table (largest x).
        task_tables.append({"x": (x_split, sx[1]), "y": (y_min, side_y_max)})
        clear_tables.append({"x": (sx[0], x_split), "y": (y_min, side_y_max)})
        params.update(side_x=sx, side_y=(y_min, side_y_max), side_task_fraction=side_frac)
    # Mount table under the robot: top at z = 0, ~1 x U(0.9, 0.94) x 0.02, trimmed so its
    # +x edge meets the front table (and its -y edge the side table).
    mc = rng.uniform([-0.02, -0.02], [0.02, 0.02])
    mount_x = (mc[0] - (fx[0] - mc[0]), fx[0])
    width = float(rng.uniform(0.9, 0.94))
    mount_y = (mc[1] - width / 2, mc[1] + width / 2)
    if side:
        half = mc[1] - params["side_y"][1]
        mount_y = (mc[1] - half, mc[1] + half)
    params.update(mount_x=mount_x, mount_y=mount_y, mount_width=width)
    cuboids = [_table_cuboid(t["x"], t["y"], h) for t in task_tables + clear_tables]
    cuboids.append(
        (
            np.array([(mount_x[0] + mount_x[1]) / 2, (mount_y[0] + mount_y[1]) / 2, -0.01]),
            np.array([mount_x[1] - mount_x[0], mount_y[1] - mount_y[0], 0.02]),
            IDENTITY_QUAT.copy(),
        )
    )
    # Objects: candidates on the task tables, rejected within 0.05 of another object;
    # the xy size limit is min(distance to the nearest object, 0.15).
    n_objects = int(rng.integers(3, 15))
    objects: list[dict] = []
    for p in _sample_table_points(rng, task_tables, 10 * n_objects):
        if len(objects) >= n_objects:
            break
        dist = min((float(_object_sdf_xy(p[None], o)[0]) for o in objects), default=1000.0)
        if dist <= 0.05:
            continue
        xy_max = min(dist, 0.15)
        if rng.random() < 0.3:
            r = float(rng.uniform(0.05, xy_max))
            height = float(rng.uniform(0.05, 0.35))
            objects.append(
                dict(kind="cylinder", center=np.array([p[0], p[1], h + height / 2]), radius=r, height=height)
            )
        else:
            dims = np.array([rng.uniform(0.05, xy_max), rng.uniform(0.05, xy_max), rng.uniform(0.05, 0.35)])
            yaw = float(rng.uniform(0.0, np.pi / 2))
            objects.append(dict(kind="cuboid", center=np.array([p[0], p[1], h + dims[2] / 2]), dims=dims, yaw=yaw))
    cylinders = []
    for o in objects:
        if o["kind"] == "cuboid":
            cuboids.append((o["center"], o["dims"], yaw_quat(o["yaw"])))
        else:
            cylinders.append((o["center"], o["radius"], o["height"], IDENTITY_QUAT.copy()))
    params.update(task_tables=task_tables, clear_tables=clear_tables, objects=objects, num_objects_requested=n_objects)
    return _geometry("tabletop", cuboids, cylinders, (), params)


def sample_tabletop_poses(rng: np.random.Generator, geom: SceneGeometry, n: int) -> np.ndarray:
    """(n, 4, 4) task poses: on a task table or an object's top, gripper pointing down."""
    p = geom.params
    xy = _sample_table_points(rng, p["task_tables"], n)
    z = np.full(n, p["table_height"])
    for o in p["objects"]:  # later objects win, as in the original loop
        top = o["center"][2] + (o["height"] if o["kind"] == "cylinder" else o["dims"][2]) / 2
        z = np.where(_object_sdf_xy(xy, o) <= 0.01, top, z)
    z = z + 0.01 + 0.11 * (1.0 - np.sqrt(rng.uniform(size=n)))
    rpy = np.stack(
        [
            rng.uniform(3 * np.pi / 4, 5 * np.pi / 4, n),
            rng.uniform(-np.pi / 8, np.pi / 8, n),
            rng.uniform(-np.pi / 2, np.pi / 2, n),
        ],
        axis=-1,
    )
    return transforms.make_transform(transforms.rpy_to_rotmat(rpy), np.stack([xy[:, 0], xy[:, 1], z], -1))


# ----------------------------------------------------------------------------- cubby

#: Pocket order: 0 top-left (+y), 1 top-right, 2 bottom-left, 3 bottom-right.
POCKET_ROW = (0, 0, 1, 1)
POCKET_COL = (0, 1, 0, 1)


def merge_flags(pocket_a: int, pocket_b: int) -> tuple[bool, bool]:
    """(remove middle shelf, remove centre wall) so pockets a and b share one merged pocket."""
    return POCKET_ROW[pocket_a] != POCKET_ROW[pocket_b], POCKET_COL[pocket_a] != POCKET_COL[pocket_b]


def sample_cubby_params(rng: np.random.Generator) -> dict:
    """The 2 x 2 cubby's random parameters (all `r(c, d)` ranges of the reference)."""
    front = radius_sample(rng, 0.55, 0.1)
    return dict(
        front=front,
        back=front + radius_sample(rng, 0.35, 0.2),
        left=radius_sample(rng, 0.7, 0.1),
        right=radius_sample(rng, -0.7, 0.1),
        bottom=radius_sample(rng, 0.2, 0.1),
        top=radius_sample(rng, 0.7, 0.1),
        mid_z=radius_sample(rng, 0.45, 0.1),
        mid_y=radius_sample(rng, 0.0, 0.1),
        thickness=radius_sample(rng, 0.02, 0.01),
        yaw=radius_sample(rng, 0.0, np.pi / 18),
    )


def cubby_geometry(params: dict, *, remove_shelf: bool = False, remove_wall: bool = False) -> SceneGeometry:
    """Seven boards and the (merged) pockets of a cubby, yawed about its centre."""
    P = params
    t = P["thickness"]
    xc, yc, zc = (P["front"] + P["back"]) / 2, (P["left"] + P["right"]) / 2, (P["top"] + P["bottom"]) / 2
    depth, width = P["back"] - P["front"], P["left"] - P["right"]
    boards = [
        ([P["back"], yc, P["top"] / 2], [t, width, P["top"]]),  # back wall, z from 0 to top
        ([xc, yc, P["bottom"]], [depth, width, t]),  # bottom
        ([xc, yc, P["top"]], [depth, width, t]),  # top
        ([xc, P["right"], zc], [depth, t, P["top"] - P["bottom"] + t]),  # right wall
        ([xc, P["left"], zc], [depth, t, P["top"] - P["bottom"] + t]),  # left wall
        ([xc, P["mid_y"], zc], [depth, 0.0 if remove_wall else t, P["top"] - P["bottom"] + t]),  # centre wall
        ([xc, yc, P["mid_z"]], [depth, width, 0.0 if remove_shelf else t]),  # middle shelf
    ]
    # Pockets (unrotated): rows split at mid_z unless the shelf is gone, columns at mid_y.
    rows = [(P["mid_z"], P["top"]), (P["bottom"], P["mid_z"])] if not remove_shelf else [(P["bottom"], P["top"])]
    cols = [(P["mid_y"], P["left"]), (P["right"], P["mid_y"])] if not remove_wall else [(P["right"], P["left"])]
    pockets = [([xc, (y0 + y1) / 2, (z0 + z1) / 2], [depth, y1 - y0, z1 - z0]) for z0, z1 in rows for y0, y1 in cols]
    R = yaw_rotmat(P["yaw"])
    pivot = np.array([xc, yc, zc])
    q = yaw_quat(P["yaw"])
    rot = lambda c: pivot + R @ (np.asarray(c, dtype=np.float64) - pivot)  # noqa: E731
    cuboids = [(rot(c), np.asarray(d, dtype=np.float64), q.copy()) for c, d in boards]
    supports = [Box(rot(c), np.asarray(d, dtype=np.float64), q.copy()) for c, d in pockets]
    st = "merged_cubby" if (remove_shelf or remove_wall) else "cubby"
    return _geometry(st, cuboids, [], supports, dict(P, remove_shelf=remove_shelf, remove_wall=remove_wall))


def sample_cubby(rng: np.random.Generator) -> SceneGeometry:
    """A 2 x 2 cubby (seven cuboids, four pockets)."""
    return cubby_geometry(sample_cubby_params(rng))


def merged_pocket_index(pocket: int, remove_shelf: bool, remove_wall: bool) -> int:
    """Index, in `cubby_geometry`'s support volumes, of the merged pocket holding an original pocket."""
    row = 0 if remove_shelf else POCKET_ROW[pocket]
    col = 0 if remove_wall else POCKET_COL[pocket]
    return row * (1 if remove_wall else 2) + col


def sample_pocket_poses(rng: np.random.Generator, volume: Box, n: int) -> np.ndarray:
    """(n, 4, 4) poses in a pocket: approach z = (cos th, sin th, 0), th ~ U(-pi/4, pi/4); x = -z_world."""
    pos = sample_in_box(rng, volume, n)
    th = rng.uniform(-np.pi / 4, np.pi / 4, n)
    z = np.stack([np.cos(th), np.sin(th), np.zeros(n)], -1)
    x = np.broadcast_to(np.array([0.0, 0.0, -1.0]), (n, 3))
    y = np.cross(z, x)
    return transforms.make_transform(np.stack([x, y, z], axis=-1), pos)


# ----------------------------------------------------------------------------- dresser

BOARD = 0.01  # body boards and dividers
DRAWER_FRONT = 0.019
DRAWER_WALL = 0.004


def sample_dresser_layout(rng: np.random.Generator, max_tries: int = 100) -> dict:
    """Dresser dimensions, pose and drawer compartments (2..5 drawers), by recursive splits."""
    for _ in range(max_tries):
        width, depth, height = radius_sample(rng, 1.0, 0.2), radius_sample(rng, 0.3, 0.1), radius_sample(rng, 0.7, 0.15)
        x, y, yaw = radius_sample(rng, 0.65, 0.1), radius_sample(rng, 0.0, 0.1), radius_sample(rng, np.pi / 2, np.pi / 3)
        drawers, dividers = [], []

        # Compartments live in the front face: u along body x (from -width/2), v along z.
        def split(u0, v0, w, h, prob):
            do_split = rng.random() < prob
            if w < 0.3 and h < 0.3:
                do_split = False
            if not do_split:
                drawers.append((u0, v0, w, h))
                return
            vertical = rng.random() < 0.5
            if w < 0.3:
                vertical = False
            if h < 0.3:
                vertical = True
            if vertical:  # a wall at the middle of the width
                dividers.append(((u0 + w / 2, v0 + h / 2), (BOARD, h)))
                nw = w / 2 - BOARD / 2
                split(u0, v0, nw, h, prob * 0.8)
                split(u0 + w / 2 + BOARD / 2, v0, nw, h, prob * 0.8)
            else:
                dividers.append(((u0 + w / 2, v0 + h / 2), (w, BOARD)))
                nh = h / 2 - BOARD / 2
                split(u0, v0 + h / 2 + BOARD / 2, w, nh, prob * 0.8)
                split(u0, v0, w, nh, prob * 0.8)

        split(-width / 2, 0.0, width, height, 0.7)
        if 2 <= len(drawers) <= 5:
            return dict(width=width, depth=depth, height=height, x=x, y=y, yaw=yaw, drawers=drawers, dividers=dividers)
    raise RuntimeError("sample_dresser_layout: no layout with 2..5 drawers")


def _drawer_support_local(u0, v0, w, h, depth, opening):
    """Drawer interior (body frame): bottom board top face eroded 0.02, up to 0.071 below the
    compartment ceiling (ray to the board above, minus 0.001 + 0.02 erosion + 0.05 lowering)."""
    dd = 0.9 * depth
    y_front = depth / 2 + opening
    floor = v0 + DRAWER_WALL
    top = v0 + h - 0.001 - 0.02 - 0.05
    sx, sy = w - 2 * DRAWER_WALL - 0.04, dd - DRAWER_WALL - 0.04
    cy = y_front - (dd - DRAWER_WALL) / 2
    return np.array([u0 + w / 2, cy, (floor + top) / 2]), np.array([sx, sy, top - floor])


def dresser_geometry(layout: dict, open_drawers: Sequence[int] = ()) -> SceneGeometry:
    """Body (5 boards), dividers and drawers (5 boxes each) with `open_drawers` pulled out fully."""
    L = layout
    W, D, Hh = L["width"], L["depth"], L["height"]
    dd = 0.9 * D
    parts = [  # body frame: x across the front, y towards the front, z up from the floor board
        ([0, 0, -BOARD / 2], [W, D, BOARD]),
        ([0, 0, Hh + BOARD / 2], [W, D, BOARD]),
        ([W / 2 + BOARD / 2, 0, Hh / 2], [BOARD, D, Hh + 2 * BOARD]),
        ([-W / 2 - BOARD / 2, 0, Hh / 2], [BOARD, D, Hh + 2 * BOARD]),
        ([0, -D / 2 + BOARD / 2, Hh / 2], [W + 2 * BOARD, BOARD, Hh + 2 * BOARD]),
    ]
    for (u, v), (sw, sh) in L["dividers"]:
        parts.append(([u, 0, v], [sw, D, sh]))
    supports_local = []
    for k, (u0, v0, w, h) in enumerate(L["drawers"]):
        opening = 0.9 * dd if k in open_drawers else 0.0
        uc, vc, yf = u0 + w / 2, v0 + h / 2, D / 2 + opening
        parts += [
            ([uc, yf + DRAWER_FRONT / 2, vc], [w, DRAWER_FRONT, h]),  # front
            ([uc, yf - (dd - DRAWER_WALL) / 2, v0 + DRAWER_WALL / 2], [w - 2 * DRAWER_WALL, dd - DRAWER_WALL, DRAWER_WALL]),
            ([uc + (w - DRAWER_WALL) / 2, yf - (dd - DRAWER_WALL) / 2, vc], [DRAWER_WALL, dd - DRAWER_WALL, h]),
            ([uc - (w - DRAWER_WALL) / 2, yf - (dd - DRAWER_WALL) / 2, vc], [DRAWER_WALL, dd - DRAWER_WALL, h]),
            ([uc, yf - dd + DRAWER_WALL / 2, vc], [w, DRAWER_WALL, h]),  # back
        ]
        supports_local.append(_drawer_support_local(u0, v0, w, h, D, opening))
    # World placement: the closed body's footprint centre at (x, y), bottom on z = 0, yawed.
    R = yaw_rotmat(L["yaw"])
    offset = np.array([0.0, DRAWER_FRONT / 2, -BOARD])  # closed bounds: y in [-D/2, D/2 + 0.019], z >= -0.01
    t = np.array([L["x"], L["y"], 0.0])
    place = lambda c: t + R @ (np.asarray(c, dtype=np.float64) - offset)  # noqa: E731
    q = yaw_quat(L["yaw"])
    cuboids = [(place(c), np.asarray(d, dtype=np.float64), q.copy()) for c, d in parts]
    supports = [Box(place(c), d, q.copy()) for c, d in supports_local]
    params = dict(L, open_drawers=tuple(open_drawers), num_drawers=len(L["drawers"]))
    return _geometry("dresser", cuboids, [], supports, params)


def sample_dresser(rng: np.random.Generator, open_drawers: Sequence[int] | None = None) -> SceneGeometry:
    """A dresser; by default two random drawers opened."""
    layout = sample_dresser_layout(rng)
    if open_drawers is None:
        open_drawers = tuple(int(i) for i in rng.choice(len(layout["drawers"]), 2, replace=False))
    return dresser_geometry(layout, open_drawers)


def sample_drawer_poses(rng: np.random.Generator, volume: Box, n: int) -> np.ndarray:
    """(n, 4, 4) poses in a drawer: x = (cos th, sin th, 0), th ~ U(-pi/4, pi/4); z = (0, 0, -1)."""
    pos = sample_in_box(rng, volume, n)
    th = rng.uniform(-np.pi / 4, np.pi / 4, n)
    x = np.stack([np.cos(th), np.sin(th), np.zeros(n)], -1)
    z = np.broadcast_to(np.array([0.0, 0.0, -1.0]), (n, 3))
    y = np.cross(z, x)
    return transforms.make_transform(np.stack([x, y, z], axis=-1), pos)


def _drawer_pairs(rng, geom: SceneGeometry):
    """Ordered drawer pairs in the original order; 70% of same-height pairs (tops within 0.05) dropped."""
    idx = rng.permutation(len(geom.support_volumes))
    tops = [v.center[2] + v.dims[2] / 2 for v in geom.support_volumes]  # yaw-only boxes: top = c + d/2
    for a in range(len(idx)):
        for b in range(a + 1, len(idx)):
            i, j = int(idx[a]), int(idx[b])
            if abs(tops[i] - tops[j]) <= 0.05 and rng.random() > 0.3:
                continue
            return i, j
    return None


# ----------------------------------------------------------------------------- configurations


@functools.lru_cache(maxsize=1)
def _default_ik():
    import jax

    from socdiff_jax.robot import ik
    from socdiff_jax.robot.kinematics import load_robot

    robot = load_robot()

    def ik_fn(T: np.ndarray, rng: np.random.Generator):
        key = jax.random.key(int(rng.integers(0, 2**31 - 1)))
        res = ik.solve_ik_batch_jit(robot, jax.numpy.asarray(T, dtype=jax.numpy.float32), key)
        return np.asarray(res.q, dtype=np.float64), np.asarray(res.success & res.distinct)

    return ik_fn


def numpy_ik_fn(num_seeds: int = 16, iters: int = 30) -> Callable:
    """A JAX-free `ik_fn` (damped least squares in numpy over random seeds): no compile time.

    Success = within 1 mm and 1 deg, like `socdiff_jax.robot.ik`; joints are clipped to
    the limits every step. Slower per pose than the jitted solver, but starts instantly.
    """
    from scipy.spatial.transform import Rotation

    lo, hi = panda.JOINT_LIMITS[:, 0], panda.JOINT_LIMITS[:, 1]
    frames = [i for i, j in enumerate(io._fk_tables()[2]) if j >= 0]  # frames of joints 1..7
    rg = panda.FRAME_INDEX["right_gripper"]

    def errors(q, Tt):
        T = io.forward_kinematics_np(q)
        e_pos = Tt[:, :3, 3] - T[:, rg, :3, 3]
        e_rot = Rotation.from_matrix(Tt[:, :3, :3] @ np.swapaxes(T[:, rg, :3, :3], -1, -2)).as_rotvec()
        return T, np.concatenate([e_pos, e_rot], -1)

    def ik_fn(T_targets: np.ndarray, rng: np.random.Generator):
        N = T_targets.shape[0]
        Tt = np.repeat(np.asarray(T_targets, dtype=np.float64), num_seeds, axis=0)
        q = rng.uniform(lo, hi, size=(N * num_seeds, 7))
        lam = np.full(len(q), 1e-2)
        T, e = errors(q, Tt)
        for _ in range(iters):
            Tf = T[:, frames]
            z = Tf[:, :, :3, 2]  # (M, 7, 3) joint axes (every Panda joint turns about its z)
            p = Tf[:, :, :3, 3]
            J = np.concatenate([np.cross(z, T[:, rg, None, :3, 3] - p), z], -1).transpose(0, 2, 1)  # (M, 6, 7)
            A = np.einsum("mij,mik->mjk", J, J) + lam[:, None, None] * np.eye(7)
            dq = np.linalg.solve(A, np.einsum("mij,mi->mj", J, e)[..., None])[..., 0]
            q_new = np.clip(q + dq, lo, hi)
            T_new, e_new = errors(q_new, Tt)
            better = np.sum(e_new**2, -1) < np.sum(e**2, -1)
            q = np.where(better[:, None], q_new, q)
            T = np.where(better[:, None, None, None], T_new, T)
            e = np.where(better[:, None], e_new, e)
            lam = np.clip(np.where(better, lam * 0.3, lam * 4.0), 1e-6, 1e3)
        success = (np.linalg.norm(e[:, :3], axis=-1) <= 1e-3) & (np.linalg.norm(e[:, 3:], axis=-1) <= np.deg2rad(1.0))
        q, success = q.reshape(N, num_seeds, 7), success.reshape(N, num_seeds)
        order = np.argsort(~success, axis=1, kind="stable")  # successes first, like solve_ik
        return np.take_along_axis(q, order[..., None], 1), np.take_along_axis(success, order, 1)

    return ik_fn


@functools.lru_cache(maxsize=4)
def default_batch_ik_fn(num_seeds: int = BATCH_IK_SEEDS) -> Callable:
    """The batch path's default `ik_fn`: socdiff_jax.robot.ik with `num_seeds` LM seeds per pose."""
    import jax

    from socdiff_jax.robot import ik
    from socdiff_jax.robot.kinematics import load_robot

    robot = load_robot()

    def ik_fn(T: np.ndarray, rng: np.random.Generator):
        key = jax.random.key(int(rng.integers(0, 2**31 - 1)))
        res = ik.solve_ik_batch_jit(robot, jax.numpy.asarray(T, dtype=jax.numpy.float32), key, num_seeds=num_seeds)
        return np.asarray(res.q, dtype=np.float64), np.asarray(res.success & res.distinct)

    return ik_fn


def default_ik_fn() -> Callable:
    """`ik_fn(T (N,4,4), rng) -> (q (N,S,7), success (N,S))` from socdiff_jax.robot.ik (jitted, 64 seeds)."""
    return _default_ik()


class MeshValidator:
    """Default `config_valid`: socdiff_jax.check.MeshChecker, one per scene (cached by identity)."""

    def __init__(self):
        self._scene = None
        self._checker = None

    def __call__(self, scene, qs: np.ndarray) -> np.ndarray:
        if scene is not self._scene:
            from socdiff_jax.check import MeshChecker  # lazy: MuJoCo loads only when needed

            self._checker, self._scene = MeshChecker(scene), scene
        return np.asarray(self._checker.configs_valid(np.asarray(qs, dtype=np.float64)), bool)


def _within_limits(qs: np.ndarray) -> np.ndarray:
    lo, hi = panda.JOINT_LIMITS[:, 0], panda.JOINT_LIMITS[:, 1]
    return np.all((qs >= lo) & (qs <= hi), axis=-1)


def _reachable(T: np.ndarray) -> np.ndarray:
    return np.linalg.norm(T[:, :3, 3] - SHOULDER, axis=-1) <= REACH_LIMIT


@functools.lru_cache(maxsize=1)
def gripper_points() -> np.ndarray:
    """(G, 3) convex-hull vertices of the hand and finger collision meshes, right_gripper frame."""
    from scipy.spatial import ConvexHull

    def hull(path):
        v = np.array([[float(x) for x in line.split()[1:4]] for line in open(path) if line.startswith("v ")])
        return v[ConvexHull(v).vertices]

    T = io.forward_kinematics_np(panda.NEUTRAL[None])[0]
    T_rg_world = np.linalg.inv(T[panda.FRAME_INDEX["right_gripper"]])
    pts = []
    flip = np.diag([-1.0, -1.0, 1.0])  # the right finger's collision mesh is turned by pi about z
    for frame, mesh, R in (
        ("panda_hand", "panda_hand", np.eye(3)),
        ("panda_leftfinger", "panda_leftfinger", np.eye(3)),
        ("panda_rightfinger", "panda_rightfinger", flip),
    ):
        v = hull(panda.collision_mesh_path(mesh)) @ R.T
        T_rg_frame = T_rg_world @ T[panda.FRAME_INDEX[frame]]
        pts.append(v @ T_rg_frame[:3, :3].T + T_rg_frame[:3, 3])
    return np.concatenate(pts)


def gripper_collides(T_world_rg: np.ndarray, geom: SceneGeometry, margin: float = 1e-4) -> np.ndarray:
    """(N, 4, 4) right_gripper poses -> (N,) bool: some gripper hull vertex lies inside an obstacle.

    A hull vertex strictly inside an obstacle means the gripper's convex hull (what MuJoCo
    collides) penetrates it, so no arm configuration reaching that pose is valid: poses
    flagged here are safely skipped before IK (the M-pi-nets floating-gripper check).
    """
    P = gripper_points()
    world = np.einsum("nij,gj->ngi", T_world_rg[:, :3, :3], P) + T_world_rg[:, None, :3, 3]  # (N, G, 3)
    hit = np.zeros(T_world_rg.shape[0], bool)
    # Bounding-sphere culling: a hull vertex can lie in a box only if the pose origin is within
    # (gripper radius + box half-diagonal) of the box centre, so far (pose, box) pairs are skipped.
    r_grip = float(np.max(np.linalg.norm(P, axis=-1)))
    origin = T_world_rg[:, :3, 3]

    def boxes_hit(centers, quats, half_diag, inside_fn):
        R = transforms.quat_to_rotmat(quats)  # (B, 3, 3)
        near = np.linalg.norm(origin[:, None, :] - centers, axis=-1) <= r_grip + half_diag + 1e-9  # (N, B)
        for b in np.flatnonzero(near.any(axis=0)):
            n = np.flatnonzero(near[:, b] & ~hit)
            if len(n):
                local = (world[n] - centers[b]) @ R[b]  # (n, G, 3) box-frame coordinates
                hit[n] |= inside_fn(local, b).any(axis=1)

    if geom.cuboid_centers.shape[0]:
        half = geom.cuboid_dims / 2 - margin
        boxes_hit(geom.cuboid_centers, geom.cuboid_quats, np.linalg.norm(geom.cuboid_dims / 2, axis=-1),
                  lambda local, b: np.all(np.abs(local) < half[b], axis=-1))
    if geom.cylinder_centers.shape[0]:
        r, hh = geom.cylinder_radii - margin, geom.cylinder_heights / 2 - margin
        boxes_hit(geom.cylinder_centers, geom.cylinder_quats, np.hypot(geom.cylinder_radii, geom.cylinder_heights / 2),
                  lambda local, b: (np.linalg.norm(local[..., :2], axis=-1) < r[b]) & (np.abs(local[..., 2]) < hh[b]))
    return hit


def filtered_poses(
    pose_sampler: Callable[[int], np.ndarray], n: int, geom: SceneGeometry | None = None, *, tries: int = 8
) -> np.ndarray:
    """(k <= n, 4, 4) sampled poses that pass the reach and gripper-vertex filters.

    Draws 4 n candidates per try, up to `tries` times, until n passed, so IK only sees
    poses that can succeed.
    """
    kept = []
    for _ in range(tries):
        T = pose_sampler(4 * n)
        ok = _reachable(T)
        if geom is not None and ok.any():
            ok[ok] = ~gripper_collides(T[ok], geom)  # the costlier filter only where the cheap one passed
        kept.extend(T[ok])
        if len(kept) >= n:
            break
    return np.stack(kept[:n]) if kept else np.zeros((0, 4, 4))


def ik_candidates(
    q: np.ndarray, success: np.ndarray, pose_ok: np.ndarray, per_pose: int = SOLUTIONS_PER_POSE
) -> tuple[np.ndarray, np.ndarray]:
    """IK output q (N, S, 7), success (N, S), pose_ok (N,) -> (cand_q (C, 7), cand_pose (C,) int).

    Up to `per_pose` successful within-limit solutions of each real pose, in solver rank order.
    """
    assert q.ndim == 3 and q.shape[2] == 7 and success.shape == q.shape[:2], (q.shape, success.shape)
    cand_q, cand_pose = [np.zeros((0, 7))], [np.zeros(0, int)]
    for i in np.flatnonzero(pose_ok):
        sols = q[i][np.asarray(success[i], bool) & _within_limits(q[i])][:per_pose]
        cand_q.append(sols)
        cand_pose.append(np.full(len(sols), i))
    return np.concatenate(cand_q), np.concatenate(cand_pose)


def find_task_config(
    rng: np.random.Generator,
    pose_sampler: Callable[[int], np.ndarray],
    valid: Callable[[np.ndarray], np.ndarray],
    ik_fn: Callable,
    *,
    volume: Box | None = None,
    geom: SceneGeometry | None = None,
    rounds: int = 4,
) -> np.ndarray | None:
    """First collision-free IK configuration of sampled poses (None after `rounds` batches).

    Each round draws poses until POSES_PER_BATCH pass the reach and gripper-vertex filters,
    solves IK for them in one call, and collision-checks up to SOLUTIONS_PER_POSE solutions
    per pose in one call; the first pose (in draw order) with a valid
    solution wins, and its FK position must lie inside `volume` when one is given.
    """
    for _ in range(rounds):
        # Draw candidates until a full IK batch passed the cheap filters (reach, gripper),
        # so the solver only sees poses that can succeed; pad a short batch by repetition.
        T = filtered_poses(pose_sampler, POSES_PER_BATCH, geom)
        if not len(T):
            continue
        n_real = len(T)
        T = np.concatenate([T, np.repeat(T[-1:], POSES_PER_BATCH - n_real, axis=0)])
        assert T.shape == (POSES_PER_BATCH, 4, 4), T.shape
        ok_pose = np.arange(POSES_PER_BATCH) < n_real
        q, success = ik_fn(T, rng)
        assert q.ndim == 3 and q.shape[0] == POSES_PER_BATCH and q.shape[2] == 7, q.shape
        cand_q, _ = ik_candidates(q, success, ok_pose)
        if not len(cand_q):
            continue
        good = valid(cand_q)
        if volume is not None and good.any():
            pos = io.forward_kinematics_np(cand_q)[:, panda.FRAME_INDEX["right_gripper"], :3, 3]
            good &= points_in_box(pos, volume)
        if good.any():
            return cand_q[np.flatnonzero(good)[0]]
    return None


def find_neutral_config(
    rng: np.random.Generator, valid: Callable[[np.ndarray], np.ndarray], *, rounds: int = 4
) -> np.ndarray | None:
    """First collision-free NEUTRAL + U(0, 0.25) per joint (None after `rounds` batches)."""
    for _ in range(rounds):
        qs = panda.NEUTRAL + rng.uniform(0.0, 0.25, size=(NEUTRAL_BATCH, 7))
        ok = _within_limits(qs) & valid(qs)
        if ok.any():
            return qs[np.flatnonzero(ok)[0]]
    return None


# ----------------------------------------------------------------------------- problems


def _spec_obstacles(geom: SceneGeometry) -> dict:
    return dict(
        cuboid_centers=geom.cuboid_centers,
        cuboid_dims=geom.cuboid_dims,
        cuboid_quats=geom.cuboid_quats,
        cylinder_centers=geom.cylinder_centers,
        cylinder_radii=geom.cylinder_radii,
        cylinder_heights=geom.cylinder_heights,
        cylinder_quats=geom.cylinder_quats,
    )


def _cube_at(position, quat) -> Box:
    return Box(np.asarray(position, dtype=np.float64).copy(), np.full(3, io.DEFAULT_TARGET_CUBE), np.asarray(quat).copy())


def _sample_scene(scene_type: str, rng: np.random.Generator):
    """(geometry, volume index a, volume index b, pose sampler for a volume index or None)."""
    if scene_type == "tabletop":
        geom = sample_tabletop(rng)
        return geom, None, None, lambda _i: (lambda n: sample_tabletop_poses(rng, geom, n))
    if scene_type in ("cubby", "merged_cubby"):
        params = sample_cubby_params(rng)
        a, b = (int(v) for v in rng.choice(4, 2, replace=False))
        if scene_type == "cubby":
            geom = cubby_geometry(params)
            ia, ib = a, b
        else:
            shelf, wall = merge_flags(a, b)
            geom = cubby_geometry(params, remove_shelf=shelf, remove_wall=wall)
            # Poses are drawn in the original pockets a and b, which now share one pocket.
            orig = cubby_geometry(params).support_volumes
            geom = dataclasses.replace(geom, params=dict(geom.params, pockets=(a, b), original_pockets=orig))
            ia, ib = merged_pocket_index(a, shelf, wall), merged_pocket_index(b, shelf, wall)
            assert ia == ib
            vols = {a: orig[a], b: orig[b]}
            return geom, a, b, lambda i: (lambda n: sample_pocket_poses(rng, vols[i], n))
        return geom, ia, ib, lambda i: (lambda n: sample_pocket_poses(rng, geom.support_volumes[i], n))
    if scene_type == "dresser":
        layout = sample_dresser_layout(rng)
        pair = _drawer_pairs(rng, dresser_geometry(layout, ()))  # heights do not depend on opening
        if pair is None:
            return None
        geom = dresser_geometry(layout, pair)
        return geom, pair[0], pair[1], lambda i: (lambda n: sample_drawer_poses(rng, geom.support_volumes[i], n))
    raise ValueError(f"unknown scene_type {scene_type!r}; expected one of {SCENE_TYPES}")


def _volume_of(geom: SceneGeometry, scene_type: str, i: int) -> Box:
    """The target volume for a pose drawn with volume index i (merged pocket for merged cubbies)."""
    if scene_type == "merged_cubby":
        p = geom.params
        return geom.support_volumes[merged_pocket_index(i, p["remove_shelf"], p["remove_wall"])]
    return geom.support_volumes[i]


def _sample_box(geom, scene_type, i):
    """The box task poses for index i are drawn in (original pocket for merged cubbies)."""
    if scene_type == "merged_cubby":
        return geom.params["original_pockets"][i]
    return geom.support_volumes[i]


def _scene_of(geom: SceneGeometry, scene_type: str, problem_type: str):
    """The padded `Scene` pytree of a geometry (what `config_valid` receives)."""
    probe = ProblemSpec(
        scene_type=scene_type,
        problem_type=problem_type,
        start=panda.NEUTRAL.copy(),
        goal_position=np.zeros(3),
        goal_quat_wxyz=IDENTITY_QUAT.copy(),
        goal_q=None,
        target_volume=_cube_at(np.zeros(3), IDENTITY_QUAT),
        **_spec_obstacles(geom),
    )
    return io.scene_from_spec(probe)


def make_spec(
    geom: SceneGeometry,
    scene_type: str,
    problem_type: str,
    start: np.ndarray,
    goal: np.ndarray,
    vs: int | None,
    vg: int | None,
    extra: dict | None = None,
) -> ProblemSpec:
    """A validated ProblemSpec from start/goal configurations (7,) and their volume indices.

    Target: the volume holding the goal (merged pocket for merged cubbies), else a 0.05 m
    cube at the goal pose; negatives: every other support volume not holding the goal.
    """
    pos, quat = io.right_gripper_pose(goal)
    if vg is None:
        target = _cube_at(pos, quat)
    else:
        target = _volume_of(geom, scene_type, vg)
    # Negative volumes: every other pocket / drawer volume that does not hold the goal.
    negatives = tuple(
        v for v in geom.support_volumes if v is not target and not points_in_box(pos[None], v)[0]
    )[:MAX_NEGATIVE_VOLUMES]
    extra = {
        "generator": "socdiff_jax.scene.generate/1",
        "start_volume": None if vs is None else int(vs),
        "goal_volume": None if vg is None else int(vg),
        **(extra or {}),
    }
    spec = ProblemSpec(
        scene_type=scene_type,
        problem_type=problem_type,
        start=np.asarray(start, dtype=np.float64),
        goal_position=pos,
        goal_quat_wxyz=quat,
        goal_q=np.asarray(goal, dtype=np.float64),
        target_volume=target,
        negative_volumes=negatives,
        extra=extra,
        **_spec_obstacles(geom),
    )
    return io.validate_spec(spec, f"generated {scene_type}/{problem_type}")


def generate_problem(
    scene_type: str,
    problem_type: str,
    rng: np.random.Generator,
    *,
    ik_fn: Callable | None = None,
    config_valid: Callable | None = None,
    max_scenes: int = 50,
) -> ProblemSpec:
    """One random problem of a family; start and goal configurations are collision-free.

    Args:
      scene_type: one of SCENE_TYPES.
      problem_type: one of PROBLEM_TYPES ("task_oriented" picks its direction at random).
      rng: the problem's generator (all randomness, IK seeds included, comes from it).
      ik_fn: (T (N,4,4), rng) -> (q (N,S,7), success (N,S)); default `default_ik_fn()`.
      config_valid: (scene: Scene, qs (M,7)) -> (M,) bool; default `MeshValidator()`.
      max_scenes: scenes to try before giving up.
    Returns:
      A validated ProblemSpec (goal_q set; goal pose = right_gripper FK of goal_q).
    """
    if scene_type not in SCENE_TYPES:
        raise ValueError(f"unknown scene_type {scene_type!r}; expected one of {SCENE_TYPES}")
    if problem_type not in PROBLEM_TYPES:
        raise ValueError(f"unknown problem_type {problem_type!r}; expected one of {PROBLEM_TYPES}")
    ik_fn = ik_fn or default_ik_fn()
    config_valid = config_valid or MeshValidator()
    for _ in range(max_scenes):
        sampled = _sample_scene(scene_type, rng)
        if sampled is None:
            continue
        geom, ia, ib, sampler_for = sampled
        scene = _scene_of(geom, scene_type, problem_type)
        valid = lambda qs: np.asarray(config_valid(scene, qs), bool)  # noqa: E731

        def task(i):
            box = None if i is None else _sample_box(geom, scene_type, i)
            return find_task_config(rng, sampler_for(i), valid, ik_fn, volume=box, geom=geom)

        # Which volume holds the task pose(s): tabletop has none (index None).
        if problem_type == "task_oriented":
            qa = task(ia)
            if qa is None:
                continue
            qb = task(ib)
            if qb is None:
                continue
            (start, vs), (goal, vg) = ((qa, ia), (qb, ib)) if rng.random() < 0.5 else ((qb, ib), (qa, ia))
        elif problem_type == "neutral_start":
            # The cheap neutral configuration first: a scene that blocks it costs no IK.
            start, vs = find_neutral_config(rng, valid), None
            if start is None:
                continue
            vg = ia if ia is None or rng.random() < 0.5 else ib
            goal = task(vg)
            if goal is None:
                continue
        else:  # neutral_goal
            goal, vg = find_neutral_config(rng, valid), None
            if goal is None:
                continue
            vs = ia if ia is None or rng.random() < 0.5 else ib
            start = task(vs)
            if start is None:
                continue
        return make_spec(geom, scene_type, problem_type, start, goal, vs, vg)
    raise RuntimeError(f"generate_problem: no valid {scene_type}/{problem_type} problem in {max_scenes} scenes")


def problem_rng(seed: int, scene_type: str, problem_type: str, index: int) -> np.random.Generator:
    """The generator of problem `index`: a child SeedSequence, independent of other problems."""
    ss = np.random.SeedSequence(
        entropy=int(seed), spawn_key=(SCENE_TYPES.index(scene_type), PROBLEM_TYPES.index(problem_type), int(index))
    )
    return np.random.default_rng(ss)


def generate_problems(
    scene_type: str,
    problem_type: str,
    n: int,
    seed: int,
    *,
    start_index: int = 0,
    ik_fn: Callable | None = None,
    config_valid: Callable | None = None,
    progress: bool = False,
) -> list[ProblemSpec]:
    """Problems start_index .. start_index + n - 1 of (family, type, seed); each from its own child seed."""
    ik_fn = ik_fn or default_ik_fn()
    config_valid = config_valid or MeshValidator()
    indices = range(start_index, start_index + n)
    if progress:
        from tqdm import tqdm

        indices = tqdm(indices, desc=f"{scene_type}/{problem_type}", unit="problem")
    return [
        generate_problem(
            scene_type, problem_type, problem_rng(seed, scene_type, problem_type, i), ik_fn=ik_fn, config_valid=config_valid
        )
        for i in indices
    ]


# ----------------------------------------------------------------------------- batch path



@dataclasses.dataclass(frozen=True, eq=False)
class ConfigPool:
    """Collision-free configurations of one scene, grouped by where their pose was drawn.

    Attributes:
      task: dict volume index (None for tabletop) -> (n_v, 7) task configurations whose
        right_gripper position lies in that volume's sampling box.
      neutral: (m, 7) collision-free NEUTRAL + U(0, 0.25) configurations.
    """

    task: dict
    neutral: np.ndarray


def _pose_volumes(scene_type: str, ia, ib) -> tuple:
    """Volume indices task poses are drawn in: all four pockets of a cubby (the scene does
    not depend on the pair), the pair's original pockets of a merged cubby, the two open
    drawers of a dresser, and (None,) for a tabletop."""
    if scene_type == "tabletop":
        return (None,)
    if scene_type == "cubby":
        return (0, 1, 2, 3)
    return (int(ia), int(ib))


def sample_config_pool(
    geom: SceneGeometry,
    scene_type: str,
    scene,
    sampler_for: Callable,
    volumes: tuple,
    rng: np.random.Generator,
    *,
    ik_fn: Callable,
    config_valid: Callable,
    max_poses: int | None = None,
    num_neutral: int = SCENE_NEUTRALS,
) -> ConfigPool:
    """One round: up to `max_poses` filtered poses split over `volumes`, ONE ik_fn call on a
    (max_poses, 4, 4) batch (padded by repetition), ONE config_valid call on every candidate."""
    max_poses = max_poses or _default_max_poses(scene_type)
    quota = max_poses // len(volumes)
    assert quota >= 1, (max_poses, volumes)
    Ts, tags = [], []
    for v in volumes:
        T = filtered_poses(sampler_for(v), quota, geom)
        Ts.append(T)
        tags.append(np.full(len(T), -1 if v is None else v))
    T, tag = np.concatenate(Ts), np.concatenate(tags)
    n_real = len(T)
    qn = panda.NEUTRAL + rng.uniform(0.0, 0.25, size=(num_neutral, 7))
    task: dict = {v: np.zeros((0, 7)) for v in volumes}
    cand_q = np.zeros((0, 7))
    if n_real:
        pad = np.repeat(T[-1:], max_poses - n_real, axis=0)
        T = np.concatenate([T, pad])
        assert T.shape == (max_poses, 4, 4), T.shape
        q, success = ik_fn(T, rng)
        assert q.ndim == 3 and q.shape[0] == max_poses and q.shape[2] == 7, q.shape
        # Every successful solution is checked: a mesh check costs far less than IK (0.15 ms
        # vs ~20 ms a pose on CPU), and few solutions are collision-free in drawers.
        cand_q, cand_pose = ik_candidates(q, success, np.arange(max_poses) < n_real, per_pose=q.shape[1])
        # The FK position must lie in the box the pose was drawn in (as find_task_config does);
        # testing it first keeps out-of-box solutions out of the (costlier) collision check.
        if len(cand_q):
            pos = io.forward_kinematics_np(cand_q)[:, panda.FRAME_INDEX["right_gripper"], :3, 3]
            inbox = np.ones(len(cand_q), bool)
            for v in volumes:
                if v is not None:
                    m = tag[cand_pose] == v
                    inbox[m] = points_in_box(pos[m], _sample_box(geom, scene_type, v))
            cand_q, cand_pose = cand_q[inbox], cand_pose[inbox]
    qs = np.concatenate([cand_q, qn])
    good = np.asarray(config_valid(scene, qs), bool) & _within_limits(qs)
    assert good.shape == (len(qs),), good.shape
    good_task, good_neutral = good[: len(cand_q)], good[len(cand_q) :]
    if len(cand_q):
        for v in volumes:
            rows = []
            for i in np.flatnonzero(tag[:n_real] == (-1 if v is None else v)):
                hit = np.flatnonzero(good_task & (cand_pose == i))[:POOL_PER_POSE]
                rows.extend(cand_q[hit])
            task[v] = np.array(rows, dtype=np.float64).reshape(-1, 7)
    return ConfigPool(task=task, neutral=qn[good_neutral])


def _default_max_poses(scene_type: str) -> int:
    m = SCENE_MAX_POSES
    return int(m[scene_type] if isinstance(m, dict) else m)


def _merge_pools(a: ConfigPool, b: ConfigPool) -> ConfigPool:
    task = {v: np.concatenate([a.task[v], b.task[v]]) for v in a.task}
    return ConfigPool(task=task, neutral=np.concatenate([a.neutral, b.neutral]))


def _pair_options(pool: ConfigPool, problem_type: str, scene_type: str, volumes: tuple) -> list:
    """Ordered (start volume, goal volume) pairs this pool can serve; "n" marks neutral."""
    have = [v for v in volumes if len(pool.task[v])]
    neutral = len(pool.neutral) > 0
    if problem_type == "task_oriented":
        if scene_type == "tabletop":
            return [(None, None)] if len(pool.task[None]) >= 2 else []
        return [(a, b) for a in have for b in have if a != b]
    if not neutral:
        return []
    if problem_type == "neutral_start":
        return [("n", v) for v in have]
    return [(v, "n") for v in have]


def _capacity(pool: ConfigPool, problem_type: str, scene_type: str, volumes: tuple) -> int:
    """How many distinct (start, goal) problems of one type the pool can make."""
    def size(v):
        return len(pool.neutral) if v == "n" else len(pool.task[v])

    total = 0
    for a, b in _pair_options(pool, problem_type, scene_type, volumes):
        total += size(a) * (size(b) - 1) if a == b else size(a) * size(b)
    return total


def generate_scene_problems(
    scene_type: str,
    rng: np.random.Generator,
    n_problems: int,
    *,
    problem_types: Sequence[str] = ("task_oriented", "neutral_start", "neutral_goal"),
    type_weights: Sequence[float] | None = None,
    ik_fn: Callable | None = None,
    config_valid: Callable | None = None,
    max_poses: int | None = None,
    num_neutral: int = SCENE_NEUTRALS,
    rounds: int = 3,
    max_scenes: int = 50,
) -> list[ProblemSpec]:
    """Up to n_problems problems in ONE sampled scene, from a pool of collision-free configurations.

    Each round solves IK for `max_poses` poses in one `ik_fn` call and checks every candidate
    (and `num_neutral` neutral configurations) in one `config_valid` call. The n_problems
    types are drawn first; rounds stop once the pool can make that many distinct problems of
    each type (types the scene cannot serve after one round are dropped). Problems pair
    pool members per type as `generate_problem` does: task_oriented in two different pockets
    (cubby) / the two open drawers (dresser) / the pair's original pockets of the merged one
    (merged cubby) / two task poses (tabletop); target and negative volumes by `make_spec`.

    Args:
      scene_type: one of SCENE_TYPES.
      rng: all randomness (scene, poses, IK seeds, pairing) comes from it.
      n_problems: most problems returned (fewer when the scene yields too few configurations).
      problem_types: types to draw from; type_weights: their probabilities (default uniform).
      ik_fn, config_valid: as in `generate_problem` (default ik_fn: `default_batch_ik_fn()`, 16 seeds).
      max_poses: the fixed IK batch size (None: SCENE_MAX_POSES[scene_type]); num_neutral: neutral candidates per round.
      rounds: IK rounds at most; max_scenes: scene draws until one is usable (dresser pairs).
    Returns:
      list of validated ProblemSpecs sharing one scene (extra["scene_problem_index"] = k).
    """
    if scene_type not in SCENE_TYPES:
        raise ValueError(f"unknown scene_type {scene_type!r}; expected one of {SCENE_TYPES}")
    problem_types = tuple(problem_types)
    for pt in problem_types:
        if pt not in PROBLEM_TYPES:
            raise ValueError(f"unknown problem_type {pt!r}; expected one of {PROBLEM_TYPES}")
    w = np.full(len(problem_types), 1.0) if type_weights is None else np.asarray(type_weights, dtype=np.float64)
    assert w.shape == (len(problem_types),) and np.all(w >= 0) and w.sum() > 0, w
    w = w / w.sum()
    ik_fn = ik_fn or default_batch_ik_fn()
    config_valid = config_valid or MeshValidator()
    for _ in range(max_scenes):
        sampled = _sample_scene(scene_type, rng)
        if sampled is not None:
            break
    else:
        return []
    geom, ia, ib, sampler_for = sampled
    volumes = _pose_volumes(scene_type, ia, ib)
    scene = _scene_of(geom, scene_type, problem_types[0])
    # The type of every problem is drawn first, so rounds stop as soon as the pool can make
    # the problems actually asked of each type (not n_problems of every type).
    types = [problem_types[int(i)] for i in rng.choice(len(problem_types), size=n_problems, p=w)]
    need = {pt: types.count(pt) for pt in problem_types if pt in types}
    pool, live = None, list(need)
    for r in range(rounds):
        new = sample_config_pool(
            geom, scene_type, scene, sampler_for, volumes, rng,
            ik_fn=ik_fn, config_valid=config_valid, max_poses=max_poses, num_neutral=num_neutral,
        )
        pool = new if pool is None else _merge_pools(pool, new)
        if r == 0:
            # A type this scene cannot serve after a full round (neutral region blocked, a
            # pocket unreachable) rarely becomes servable: later rounds only fill the others.
            live = [pt for pt in need if _capacity(pool, pt, scene_type, volumes) > 0]
        if all(_capacity(pool, pt, scene_type, volumes) >= need[pt] for pt in live):
            break
    return problems_from_pool(geom, scene_type, pool, volumes, rng, types)


def problems_from_pool(
    geom: SceneGeometry,
    scene_type: str,
    pool: ConfigPool,
    volumes: tuple,
    rng: np.random.Generator,
    types: Sequence[str],
) -> list[ProblemSpec]:
    """Pair pool members into distinct problems of the given types, in order (least-used
    members first); a type the pool cannot serve, or has run out of new pairs for, is skipped."""
    used: dict = {}  # (volume key, row) -> times used; spreads problems over the pool
    seen = set()
    specs = []
    options = {pt: _pair_options(pool, pt, scene_type, volumes) for pt in set(types)}

    def pick(v, exclude=None):
        rows = pool.neutral if v == "n" else pool.task[v]
        idx = [i for i in range(len(rows)) if (v, i) != exclude]
        counts = np.array([used.get((v, i), 0) for i in idx], dtype=np.float64)
        # Least-used first, random among ties (uniform noise < 1 keeps the count order).
        i = idx[int(np.argmin(counts + rng.uniform(0.0, 0.5, len(idx))))]
        return (v, i), rows[i]

    for pt in types:
        if not options[pt]:
            continue
        for _ in range(32):  # redraws when the pair was already used (cheap: no geometry)
            a, b = options[pt][int(rng.integers(len(options[pt])))]
            ka, qa = pick(a)
            kb, qb = pick(b, exclude=ka)
            if (pt, ka, kb) not in seen:
                break
        else:
            continue
        seen.add((pt, ka, kb))
        used[ka] = used.get(ka, 0) + 1
        used[kb] = used.get(kb, 0) + 1
        vs = None if a == "n" else a
        vg = None if b == "n" else b
        specs.append(make_spec(geom, scene_type, pt, qa, qb, vs, vg, extra={"scene_problem_index": len(specs)}))
    return specs


def scene_rng(seed: int, scene_type: str, problem_types: Sequence[str], slot: int, attempt: int) -> np.random.Generator:
    """The generator of scene slot `slot` (attempt `attempt`), disjoint from `problem_rng`'s streams."""
    code = sum(2 ** PROBLEM_TYPES.index(t) for t in set(problem_types))
    ss = np.random.SeedSequence(
        entropy=int(seed), spawn_key=(SCENE_TYPES.index(scene_type), 100 + code, int(slot), int(attempt))
    )
    return np.random.default_rng(ss)


def generate_problems_per_scene(
    scene_type: str,
    n: int,
    seed: int,
    per_scene: int,
    *,
    problem_types: Sequence[str] = ("task_oriented", "neutral_start", "neutral_goal"),
    type_weights: Sequence[float] | None = None,
    start_index: int = 0,
    ik_fn: Callable | None = None,
    config_valid: Callable | None = None,
    max_poses: int | None = None,
    max_attempts: int = 20,
    progress: bool = False,
) -> list[ProblemSpec]:
    """Problems start_index .. start_index + n - 1, `per_scene` per scene slot (batch path).

    Problem i is number i % per_scene of slot i // per_scene; a slot fills from scenes
    `scene_rng(seed, ..., slot, attempt)`, attempt = 0, 1, ..., so any shard of indices
    gives the same problems as the whole run.
    """
    assert per_scene >= 1 and n >= 0, (per_scene, n)
    ik_fn = ik_fn or default_batch_ik_fn()
    config_valid = config_valid or MeshValidator()
    first, last = start_index // per_scene, (start_index + n - 1) // per_scene
    slots = range(first, last + 1) if n else range(0)
    if progress:
        from tqdm import tqdm

        slots = tqdm(slots, desc=f"{scene_type} scenes", unit="scene")
    out = []
    for j in slots:
        got: list = []
        for attempt in range(max_attempts):
            rng = scene_rng(seed, scene_type, problem_types, j, attempt)
            got += generate_scene_problems(
                scene_type, rng, per_scene - len(got), problem_types=problem_types, type_weights=type_weights,
                ik_fn=ik_fn, config_valid=config_valid, max_poses=max_poses,
            )
            if len(got) >= per_scene:
                break
        else:
            raise RuntimeError(f"generate_problems_per_scene: slot {j} of {scene_type} got {len(got)} < {per_scene}")
        lo = max(start_index - j * per_scene, 0)
        hi = min(start_index + n - j * per_scene, per_scene)
        out.extend(got[lo:hi])
    assert len(out) == n, (len(out), n)
    return out
