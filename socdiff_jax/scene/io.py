"""Problem and trajectory files: `ProblemSpec` (plain numpy), JSON / JSON Lines / HDF5.

Single problem, JSON (``socdiff.problem/1``)::

    {"format": "socdiff.problem/1", "scene_type": "cubby", "problem_type": "task_oriented",
     "start": [7 floats, rad],
     "goal": {"pose": {"position": [x, y, z], "quaternion_wxyz": [w, x, y, z]},
              "q": [7 floats, optional]},
     "target_volume": {"center": [3], "dims": [3], "quaternion_wxyz": [4]},
     "negative_volumes": [{"center": ..., "dims": ..., "quaternion_wxyz": ...}],
     "obstacles": {"cuboids": [{"center": [3], "dims": [3], "quaternion_wxyz": [4]}],
                   "cylinders": [{"center": [3], "radius": r, "height": h,
                                  "quaternion_wxyz": [4]}]}}

Required: format, scene_type, problem_type, start, goal (a pose, a configuration `q`
or both; a `q` alone gives pose = right_gripper FK of q). Optional: target_volume
(default: a 0.05 m cube at the goal pose), negative_volumes (default none), obstacles
(default none). Goal poses are in the `right_gripper` frame. Unknown top-level fields
are kept in `ProblemSpec.extra` and written back unchanged.

Problem sets: JSON Lines (``.jsonl``), one problem object per line, or HDF5
(``.h5`` / ``.hdf5``, see `save_problem_set`). Trajectories:
``{"format": "socdiff.trajectory/1", "waypoints": [[7 floats] x H], ...meta}``.
"""
from __future__ import annotations

import dataclasses
import functools
import json
import os
import pathlib
import tempfile
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

from socdiff_jax import transforms
from socdiff_jax.cli import InputError
from socdiff_jax.robot import panda
from socdiff_jax.scene.types import (
    MAX_CUBOIDS,
    MAX_CYLINDERS,
    MAX_NEGATIVE_VOLUMES,
    PROBLEM_TYPES,
    SCENE_TYPES,
)

PROBLEM_FORMAT = "socdiff.problem/1"
TRAJECTORY_FORMAT = "socdiff.trajectory/1"
#: Quaternions further than this from unit norm are rejected; closer ones are normalised.
QUAT_NORM_TOLERANCE = 1e-3
#: Side of the default target cube around a goal pose (M-pi-nets tabletop rule).
DEFAULT_TARGET_CUBE = 0.05
_KNOWN_KEYS = (
    "format",
    "scene_type",
    "problem_type",
    "start",
    "goal",
    "target_volume",
    "negative_volumes",
    "obstacles",
)
_IDENTITY_QUAT = np.array([1.0, 0.0, 0.0, 0.0])
_F32_MAX = float(np.finfo(np.float32).max)


@dataclasses.dataclass(frozen=True, eq=False)
class Box:
    """An oriented box (target / negative volume), world frame.

    Attributes:
      center: (3,) m; dims: (3,) full side lengths, m; quat_wxyz: (4,) unit.
    """

    center: np.ndarray
    dims: np.ndarray
    quat_wxyz: np.ndarray


@dataclasses.dataclass(frozen=True, eq=False)
class ProblemSpec:
    """One planning problem in plain numpy / python values (what files hold).

    Attributes:
      scene_type: one of SCENE_TYPES.
      problem_type: one of PROBLEM_TYPES.
      start: (7,) start configuration, rad.
      goal_position: (3,) right_gripper target position, m.
      goal_quat_wxyz: (4,) right_gripper target orientation, unit.
      goal_q: (7,) goal configuration or None.
      target_volume: Box.
      negative_volumes: tuple of Box.
      cuboid_centers: (n, 3); cuboid_dims: (n, 3) full sides; cuboid_quats: (n, 4) wxyz.
      cylinder_centers: (m, 3); cylinder_radii: (m,); cylinder_heights: (m,) full
        height along local z; cylinder_quats: (m, 4) wxyz.
      extra: unknown top-level JSON fields, kept for the round trip.
    """

    scene_type: str
    problem_type: str
    start: np.ndarray
    goal_position: np.ndarray
    goal_quat_wxyz: np.ndarray
    goal_q: np.ndarray | None
    target_volume: Box
    negative_volumes: tuple = ()
    cuboid_centers: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 3)))
    cuboid_dims: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 3)))
    cuboid_quats: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 4)))
    cylinder_centers: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 3)))
    cylinder_radii: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0,)))
    cylinder_heights: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0,)))
    cylinder_quats: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 4)))
    extra: dict = dataclasses.field(default_factory=dict)

    @property
    def num_cuboids(self) -> int:
        return int(self.cuboid_centers.shape[0])

    @property
    def num_cylinders(self) -> int:
        return int(self.cylinder_centers.shape[0])

    def replace(self, **changes) -> ProblemSpec:
        """A copy with some fields changed."""
        return dataclasses.replace(self, **changes)


# ----------------------------------------------------------------------------- FK (numpy)


@functools.lru_cache(maxsize=1)
def _fk_tables():
    from socdiff_jax.robot.kinematics import load_robot

    robot = load_robot()
    return (
        np.asarray(robot.T_parent_origin, dtype=np.float64),
        np.asarray(robot.axis, dtype=np.float64),
        robot.joint_index,
        robot.parent,
    )


def forward_kinematics_np(qs: np.ndarray) -> np.ndarray:
    """Batched numpy FK, (N, 7) -> T_world_frame (N, F, 4, 4) in FRAME_NAMES order."""
    qs = np.asarray(qs, dtype=np.float64)
    assert qs.ndim == 2 and qs.shape[1] == 7, qs.shape
    T_po, axis, jidx, parent = _fk_tables()
    n = qs.shape[0]
    out = np.empty((n, len(jidx), 4, 4))
    for f in range(len(jidx)):
        T = np.broadcast_to(T_po[f], (n, 4, 4))
        if jidx[f] >= 0:
            # Every Panda joint axis is +z of its frame, but stay general: Rodrigues.
            a = axis[f]
            c, s = np.cos(qs[:, jidx[f]]), np.sin(qs[:, jidx[f]])
            K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
            R = np.eye(3) + s[:, None, None] * K + (1 - c)[:, None, None] * (K @ K)
            J = np.zeros((n, 4, 4))
            J[:, :3, :3] = R
            J[:, 3, 3] = 1.0
            T = T @ J
        out[:, f] = T if parent[f] < 0 else out[:, parent[f]] @ T
    return out


def right_gripper_pose(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """right_gripper (position (3,), quat_wxyz (4,)) of one configuration (7,)."""
    T = forward_kinematics_np(np.asarray(q, dtype=np.float64)[None])[0, panda.FRAME_INDEX["right_gripper"]]
    return T[:3, 3].copy(), transforms.rotmat_to_quat(T[:3, :3])


# ----------------------------------------------------------------------------- validation


def _where(source, field) -> str:
    return f"{source}: field '{field}'"


def _array(value, shape, source, field, *, allow_none=False) -> np.ndarray | None:
    """A finite float array of the given shape (-1 = any), or InputError naming the field."""
    if value is None:
        if allow_none:
            return None
        raise InputError(f"{_where(source, field)}: missing")
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{_where(source, field)}: not numeric ({exc})") from None
    if arr.ndim != len(shape) or any(s not in (-1, a) for s, a in zip(shape, arr.shape)):
        want = "x".join("n" if s == -1 else str(s) for s in shape) or "scalar"
        raise InputError(f"{_where(source, field)}: expected shape {want}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{_where(source, field)}: contains NaN or inf")
    if arr.size and np.max(np.abs(arr)) > _F32_MAX:
        # finite in float64, but inf once the planner casts the problem to float32
        raise InputError(f"{_where(source, field)}: {np.max(np.abs(arr)):.3g} exceeds the float32 range")
    return arr


def _quat(value, source, field) -> np.ndarray:
    q = _array(value, (4,), source, field)
    norm = float(np.linalg.norm(q))
    if abs(norm - 1.0) > QUAT_NORM_TOLERANCE:
        raise InputError(f"{_where(source, field)}: quaternion norm {norm:.6g} is not 1 (tolerance {QUAT_NORM_TOLERANCE})")
    # Leave already-unit quaternions bit-identical, so save/load round trips are exact.
    return q if abs(norm - 1.0) < 1e-12 else q / norm


def _quats(value, n, source, field) -> np.ndarray:
    """field = (list name, member name): errors name 'list[i].member'."""
    lst, member = field
    q = _array(value, (n, 4), source, f"{lst}.{member}")
    norms = np.linalg.norm(q, axis=-1)
    bad = np.flatnonzero(np.abs(norms - 1.0) > QUAT_NORM_TOLERANCE)
    if bad.size:
        i = int(bad[0])
        raise InputError(f"{_where(source, f'{lst}[{i}].{member}')}: quaternion norm {norms[i]:.6g} is not 1 (tolerance {QUAT_NORM_TOLERANCE})")
    return np.where(np.abs(norms - 1.0)[:, None] < 1e-12, q, q / norms[:, None])


def _config(value, source, field, *, allow_none=False) -> np.ndarray | None:
    q = _array(value, (7,), source, field, allow_none=allow_none)
    if q is None:
        return None
    lo, hi = panda.JOINT_LIMITS[:, 0], panda.JOINT_LIMITS[:, 1]
    tol = panda.JOINT_LIMIT_TOLERANCE
    bad = np.flatnonzero((q < lo - tol) | (q > hi + tol))
    if bad.size:
        j = int(bad[0])
        raise InputError(
            f"{_where(source, field)}: joint {j + 1} = {q[j]:.6g} rad is outside the limits [{lo[j]}, {hi[j]}]"
        )
    return q


def _nonneg(arr, source, field):
    """field = (list name, member name): errors name 'list[i].member'."""
    bad = np.flatnonzero(np.asarray(arr).reshape(arr.shape[0], -1).min(axis=1) < 0) if arr.size else []
    if len(bad):
        raise InputError(f"{_where(source, f'{field[0]}[{int(bad[0])}].{field[1]}')}: negative size")
    return arr


def validate_spec(spec: ProblemSpec, source: str = "<spec>") -> ProblemSpec:
    """Check every field of a spec; returns it with quaternions normalised (InputError otherwise)."""
    if spec.scene_type not in SCENE_TYPES:
        raise InputError(f"{_where(source, 'scene_type')}: {spec.scene_type!r} is not one of {SCENE_TYPES}")
    if spec.problem_type not in PROBLEM_TYPES:
        raise InputError(f"{_where(source, 'problem_type')}: {spec.problem_type!r} is not one of {PROBLEM_TYPES}")
    start = _config(spec.start, source, "start")
    goal_q = _config(spec.goal_q, source, "goal.q", allow_none=True)
    pos = _array(spec.goal_position, (3,), source, "goal.pose.position")
    quat = _quat(spec.goal_quat_wxyz, source, "goal.pose.quaternion_wxyz")
    tv = _box(spec.target_volume, source, "target_volume")
    negs = tuple(_box(b, source, f"negative_volumes[{i}]") for i, b in enumerate(spec.negative_volumes))
    cc = _array(spec.cuboid_centers, (-1, 3), source, "obstacles.cuboids.center")
    n = cc.shape[0]
    cd = _nonneg(_array(spec.cuboid_dims, (n, 3), source, "obstacles.cuboids.dims"), source, ("obstacles.cuboids", "dims"))
    cq = _quats(spec.cuboid_quats, n, source, ("obstacles.cuboids", "quaternion_wxyz"))
    yc = _array(spec.cylinder_centers, (-1, 3), source, "obstacles.cylinders.center")
    m = yc.shape[0]
    yr = _nonneg(_array(spec.cylinder_radii, (m,), source, "obstacles.cylinders.radius"), source, ("obstacles.cylinders", "radius"))
    yh = _nonneg(_array(spec.cylinder_heights, (m,), source, "obstacles.cylinders.height"), source, ("obstacles.cylinders", "height"))
    yq = _quats(spec.cylinder_quats, m, source, ("obstacles.cylinders", "quaternion_wxyz"))
    if not isinstance(spec.extra, dict):
        raise InputError(f"{_where(source, 'extra')}: must be a dict")
    return dataclasses.replace(
        spec,
        start=start,
        goal_q=goal_q,
        goal_position=pos,
        goal_quat_wxyz=quat,
        target_volume=tv,
        negative_volumes=negs,
        cuboid_centers=cc,
        cuboid_dims=cd,
        cuboid_quats=cq,
        cylinder_centers=yc,
        cylinder_radii=yr,
        cylinder_heights=yh,
        cylinder_quats=yq,
    )


def _box(box, source, field) -> Box:
    if not isinstance(box, Box):
        raise InputError(f"{_where(source, field)}: expected a box, got {type(box).__name__}")
    dims = _array(box.dims, (3,), source, f"{field}.dims")
    if np.any(dims < 0):
        raise InputError(f"{_where(source, f'{field}.dims')}: negative size")
    return Box(
        center=_array(box.center, (3,), source, f"{field}.center"),
        dims=dims,
        quat_wxyz=_quat(box.quat_wxyz, source, f"{field}.quaternion_wxyz"),
    )


# ----------------------------------------------------------------------------- feasibility


def reach_bound() -> tuple[np.ndarray, float]:
    """(origin (3,), radius m): every right_gripper position lies within radius of origin.

    origin is the panda_link1 frame origin (fixed: it does not move with any joint); the
    radius is the sum of the frame offsets from panda_link2 down to right_gripper (the
    triangle inequality), so a goal position outside it is unreachable by any configuration.
    """
    T_po, _, _, parent = _fk_tables()
    f, radius = panda.FRAME_INDEX["right_gripper"], 0.0
    link1 = panda.FRAME_INDEX["panda_link1"]
    while f != link1:
        radius += float(np.linalg.norm(T_po[f][:3, 3]))
        f = parent[f]
    origin = np.asarray(T_po[panda.FRAME_INDEX["panda_link0"]] @ T_po[link1])[:3, 3]
    return origin, radius


def _collision_message(report: dict, i: int) -> str | None:
    if not report["env_free"][i]:
        pair = report["env_pair"][i]
        return f"collides with the scene ({pair[0]} touches {pair[1]})" if pair else "collides with the scene"
    if not report["self_free"][i]:
        pair = report["self_pair"][i]
        return f"collides with itself ({pair[0]} touches {pair[1]})" if pair else "collides with itself"
    return None


def validate_feasible(spec: ProblemSpec, source: str = "<spec>", *, checker=None) -> None:
    """InputError unless the start (and a given goal q) is collision-free and the goal pose is in reach.

    The mesh check is the MuJoCo one of `socdiff check` (`check.MeshChecker`, built for the
    spec's scene unless given). Joint limits and formats are `validate_spec`'s job.
    """
    origin, radius = reach_bound()
    d = float(np.linalg.norm(np.asarray(spec.goal_position, float) - origin))
    if d > radius:
        raise InputError(f"{_where(source, 'goal.pose.position')}: {d:.3f} m from the shoulder, beyond the "
                         f"arm's reach ({radius:.3f} m): no configuration reaches it")
    if checker is None:
        from socdiff_jax.check import MeshChecker, report

        checker = MeshChecker(report.problem_fields(spec)["scene"])  # as `socdiff check` builds it
    qs = [("start", spec.start)] + ([("goal.q", spec.goal_q)] if spec.goal_q is not None else [])
    report = checker.config_report(np.stack([q for _, q in qs]))
    for i, (field, _) in enumerate(qs):
        msg = _collision_message(report, i)
        if msg:
            raise InputError(f"{_where(source, field)}: configuration {msg} (MuJoCo mesh check)")


# ----------------------------------------------------------------------------- dict <-> spec


def _get(d: dict, key: str, source: str, field: str, *, required=True, kind=dict):
    if not isinstance(d, dict):
        raise InputError(f"{_where(source, field.rsplit('.', 1)[0] if '.' in field else field)}: expected an object")
    if key not in d:
        if required:
            raise InputError(f"{_where(source, field)}: missing")
        return None
    value = d[key]
    if kind is not None and not isinstance(value, kind):
        raise InputError(f"{_where(source, field)}: expected {kind.__name__ if isinstance(kind, type) else kind}, got {type(value).__name__}")
    return value


def _box_from_dict(d, source, field) -> Box:
    if not isinstance(d, dict):
        raise InputError(f"{_where(source, field)}: expected an object with center, dims, quaternion_wxyz")
    return Box(
        center=_array(_get(d, "center", source, f"{field}.center", kind=None), (3,), source, f"{field}.center"),
        dims=_array(_get(d, "dims", source, f"{field}.dims", kind=None), (3,), source, f"{field}.dims"),
        quat_wxyz=_array(
            d.get("quaternion_wxyz", _IDENTITY_QUAT.tolist()), (4,), source, f"{field}.quaternion_wxyz"
        ),
    )


def default_target_volume(position: np.ndarray, quat_wxyz: np.ndarray | None = None) -> Box:
    """A DEFAULT_TARGET_CUBE cube centred at a goal pose (oriented with it when given)."""
    quat = _IDENTITY_QUAT if quat_wxyz is None else np.asarray(quat_wxyz, dtype=np.float64)
    return Box(np.asarray(position, dtype=np.float64).copy(), np.full(3, DEFAULT_TARGET_CUBE), quat / np.linalg.norm(quat))


def spec_from_dict(d: dict, source: str = "<dict>") -> ProblemSpec:
    """Parse and validate one `socdiff.problem/1` object (InputError names the bad field)."""
    if not isinstance(d, dict):
        raise InputError(f"{source}: expected a JSON object, got {type(d).__name__}")
    fmt = _get(d, "format", source, "format", kind=str)
    if fmt != PROBLEM_FORMAT:
        raise InputError(f"{_where(source, 'format')}: {fmt!r} is not {PROBLEM_FORMAT!r}")
    scene_type = _get(d, "scene_type", source, "scene_type", kind=str)
    problem_type = _get(d, "problem_type", source, "problem_type", kind=str)
    start = _get(d, "start", source, "start", kind=list)
    goal = _get(d, "goal", source, "goal", kind=dict)
    pose = _get(goal, "pose", source, "goal.pose", required=False, kind=dict)
    goal_q = _config(goal.get("q"), source, "goal.q", allow_none=True)
    if pose is None and goal_q is None:
        raise InputError(f"{_where(source, 'goal')}: needs a 'pose', a 'q' or both")
    if pose is not None:
        pos = _array(_get(pose, "position", source, "goal.pose.position", kind=None), (3,), source, "goal.pose.position")
        quat = _quat(_get(pose, "quaternion_wxyz", source, "goal.pose.quaternion_wxyz", kind=None), source, "goal.pose.quaternion_wxyz")
    else:
        pos, quat = right_gripper_pose(goal_q)
    tv = d.get("target_volume")
    target = default_target_volume(pos, quat) if tv is None else _box_from_dict(tv, source, "target_volume")
    negs_raw = _get(d, "negative_volumes", source, "negative_volumes", required=False, kind=list) or []
    negs = tuple(_box_from_dict(b, source, f"negative_volumes[{i}]") for i, b in enumerate(negs_raw))
    obstacles = _get(d, "obstacles", source, "obstacles", required=False, kind=dict) or {}
    cubs = _get(obstacles, "cuboids", source, "obstacles.cuboids", required=False, kind=list) or []
    cyls = _get(obstacles, "cylinders", source, "obstacles.cylinders", required=False, kind=list) or []
    cc, cd, cq = [], [], []
    for i, c in enumerate(cubs):
        b = _box_from_dict(c, source, f"obstacles.cuboids[{i}]")
        cc.append(b.center), cd.append(b.dims), cq.append(b.quat_wxyz)
    yc, yr, yh, yq = [], [], [], []
    for i, c in enumerate(cyls):
        f = f"obstacles.cylinders[{i}]"
        if not isinstance(c, dict):
            raise InputError(f"{_where(source, f)}: expected an object with center, radius, height, quaternion_wxyz")
        yc.append(_array(_get(c, "center", source, f"{f}.center", kind=None), (3,), source, f"{f}.center"))
        yr.append(_array(_get(c, "radius", source, f"{f}.radius", kind=None), (), source, f"{f}.radius"))
        yh.append(_array(_get(c, "height", source, f"{f}.height", kind=None), (), source, f"{f}.height"))
        yq.append(_array(c.get("quaternion_wxyz", _IDENTITY_QUAT.tolist()), (4,), source, f"{f}.quaternion_wxyz"))
    spec = ProblemSpec(
        scene_type=scene_type,
        problem_type=problem_type,
        start=_array(start, (7,), source, "start"),
        goal_position=pos,
        goal_quat_wxyz=quat,
        goal_q=goal_q,
        target_volume=target,
        negative_volumes=negs,
        cuboid_centers=np.array(cc, dtype=np.float64).reshape(-1, 3),
        cuboid_dims=np.array(cd, dtype=np.float64).reshape(-1, 3),
        cuboid_quats=np.array(cq, dtype=np.float64).reshape(-1, 4),
        cylinder_centers=np.array(yc, dtype=np.float64).reshape(-1, 3),
        cylinder_radii=np.array(yr, dtype=np.float64).reshape(-1),
        cylinder_heights=np.array(yh, dtype=np.float64).reshape(-1),
        cylinder_quats=np.array(yq, dtype=np.float64).reshape(-1, 4),
        extra={k: v for k, v in d.items() if k not in _KNOWN_KEYS},
    )
    return validate_spec(spec, source)


def _l(a) -> list:
    return np.asarray(a, dtype=np.float64).tolist()


def _box_dict(b: Box) -> dict:
    return {"center": _l(b.center), "dims": _l(b.dims), "quaternion_wxyz": _l(b.quat_wxyz)}


def spec_to_dict(spec: ProblemSpec) -> dict:
    """The `socdiff.problem/1` object of a spec (extra fields appended)."""
    goal: dict[str, Any] = {"pose": {"position": _l(spec.goal_position), "quaternion_wxyz": _l(spec.goal_quat_wxyz)}}
    if spec.goal_q is not None:
        goal["q"] = _l(spec.goal_q)
    d = {
        "format": PROBLEM_FORMAT,
        "scene_type": spec.scene_type,
        "problem_type": spec.problem_type,
        "start": _l(spec.start),
        "goal": goal,
        "target_volume": _box_dict(spec.target_volume),
        "negative_volumes": [_box_dict(b) for b in spec.negative_volumes],
        "obstacles": {
            "cuboids": [
                {"center": _l(c), "dims": _l(s), "quaternion_wxyz": _l(q)}
                for c, s, q in zip(spec.cuboid_centers, spec.cuboid_dims, spec.cuboid_quats)
            ],
            "cylinders": [
                {"center": _l(c), "radius": float(r), "height": float(h), "quaternion_wxyz": _l(q)}
                for c, r, h, q in zip(spec.cylinder_centers, spec.cylinder_radii, spec.cylinder_heights, spec.cylinder_quats)
            ],
        },
    }
    for k, v in spec.extra.items():
        if k not in d:
            d[k] = v
    return d


# ----------------------------------------------------------------------------- files


def _umask_mode() -> int:
    """0o666 less the process umask (mkstemp files are 0o600; written files should not be)."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


def atomic_write(path, write_fn, mode="w") -> None:
    """Write through a temporary file in the same folder, then os.replace (no torn files)."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=str(path.parent))
    try:
        with os.fdopen(fd, mode) as f:
            write_fn(f)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, _umask_mode())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def read_json(path) -> Any:
    """A JSON file's document, or InputError saying why not (missing, a folder, not UTF-8, not JSON, too deep)."""
    text = _read_text(path)
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}: not valid JSON ({exc})") from None
    except RecursionError:
        raise InputError(f"{path}: not valid JSON (nested too deeply)") from None


def _read_text(path) -> str:
    """A file's UTF-8 text, or InputError saying why not (missing, a folder, unreadable, not text)."""
    path = pathlib.Path(path)
    try:
        return path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise InputError(f"{path}: is a folder, not a file") from None
    except UnicodeDecodeError as exc:
        raise InputError(f"{path}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc})") from None


def load_problem(path) -> ProblemSpec:
    """Read and validate one `socdiff.problem/1` JSON file."""
    return spec_from_dict(read_json(path), str(path))


def save_problem(spec: ProblemSpec, path) -> None:
    """Write one problem as JSON, atomically (tmp file + os.replace)."""
    spec = validate_spec(spec, str(path))
    text = json.dumps(spec_to_dict(spec), indent=1)
    atomic_write(path, lambda f: f.write(text + "\n"))


def _is_hdf5(path) -> bool:
    return pathlib.Path(path).suffix.lower() in (".h5", ".hdf5")


def load_problem_set(path) -> list[ProblemSpec]:
    """Read a problem set: JSON Lines (one problem object per line) or HDF5 (.h5/.hdf5)."""
    path = pathlib.Path(path)
    if _is_hdf5(path):
        return _load_problem_set_hdf5(path)
    lines = _read_text(path).splitlines()
    specs = []
    for i, line in enumerate(lines):
        if not line.strip():
            continue
        try:
            d = json.loads(line)
        except json.JSONDecodeError as exc:
            raise InputError(f"{path}: line {i + 1}: not valid JSON ({exc})") from None
        except RecursionError:
            raise InputError(f"{path}: line {i + 1}: not valid JSON (nested too deeply)") from None
        specs.append(spec_from_dict(d, f"{path}: line {i + 1}"))
    return specs


def save_problem_set(specs: Iterable[ProblemSpec], path) -> None:
    """Write a problem set atomically: JSON Lines (one problem per line), or HDF5 for .h5/.hdf5."""
    specs = [validate_spec(s, f"{path}: problem {i}") for i, s in enumerate(specs)]
    if _is_hdf5(path):
        _save_problem_set_hdf5(specs, path)
        return
    lines = [json.dumps(spec_to_dict(s), separators=(",", ":")) for s in specs]
    atomic_write(path, lambda f: f.write("".join(line + "\n" for line in lines)))


# HDF5 layout (P problems, ragged lists padded, with counts so the round trip is exact):
#   start (P,7), goal_position (P,3), goal_quat_wxyz (P,4), goal_q (P,7), has_goal_q (P,),
#   target_center/target_dims/target_quat (P,3/3/4), negative_center/dims/quat (P,N,·),
#   num_negative (P,), cuboid_centers/dims/quaternions (P,C,·), num_cuboids (P,),
#   cylinder_centers (P,Y,3), cylinder_radii (P,Y), cylinder_heights (P,Y),
#   cylinder_quaternions (P,Y,4), num_cylinders (P,), scene_type / problem_type (P,) strings,
#   extra (P,) JSON strings; attribute format = "socdiff.problem_set/1".


def _save_problem_set_hdf5(specs: Sequence[ProblemSpec], path) -> None:
    import h5py

    P = len(specs)
    C = max([s.num_cuboids for s in specs] + [1])
    Y = max([s.num_cylinders for s in specs] + [1])
    N = max([len(s.negative_volumes) for s in specs] + [1])
    arr = {
        "start": np.zeros((P, 7)),
        "goal_position": np.zeros((P, 3)),
        "goal_quat_wxyz": np.zeros((P, 4)),
        "goal_q": np.zeros((P, 7)),
        "has_goal_q": np.zeros((P,), bool),
        "target_center": np.zeros((P, 3)),
        "target_dims": np.zeros((P, 3)),
        "target_quat": np.zeros((P, 4)),
        "negative_center": np.zeros((P, N, 3)),
        "negative_dims": np.zeros((P, N, 3)),
        "negative_quat": np.tile(_IDENTITY_QUAT, (P, N, 1)),
        "num_negative": np.zeros((P,), np.int32),
        "cuboid_centers": np.zeros((P, C, 3)),
        "cuboid_dims": np.zeros((P, C, 3)),
        "cuboid_quaternions": np.tile(_IDENTITY_QUAT, (P, C, 1)),
        "num_cuboids": np.zeros((P,), np.int32),
        "cylinder_centers": np.zeros((P, Y, 3)),
        "cylinder_radii": np.zeros((P, Y)),
        "cylinder_heights": np.zeros((P, Y)),
        "cylinder_quaternions": np.tile(_IDENTITY_QUAT, (P, Y, 1)),
        "num_cylinders": np.zeros((P,), np.int32),
    }
    for i, s in enumerate(specs):
        arr["start"][i] = s.start
        arr["goal_position"][i] = s.goal_position
        arr["goal_quat_wxyz"][i] = s.goal_quat_wxyz
        if s.goal_q is not None:
            arr["goal_q"][i], arr["has_goal_q"][i] = s.goal_q, True
        arr["target_center"][i] = s.target_volume.center
        arr["target_dims"][i] = s.target_volume.dims
        arr["target_quat"][i] = s.target_volume.quat_wxyz
        for j, b in enumerate(s.negative_volumes):
            arr["negative_center"][i, j], arr["negative_dims"][i, j], arr["negative_quat"][i, j] = b.center, b.dims, b.quat_wxyz
        arr["num_negative"][i] = len(s.negative_volumes)
        n, m = s.num_cuboids, s.num_cylinders
        arr["cuboid_centers"][i, :n], arr["cuboid_dims"][i, :n], arr["cuboid_quaternions"][i, :n] = (
            s.cuboid_centers,
            s.cuboid_dims,
            s.cuboid_quats,
        )
        arr["num_cuboids"][i] = n
        arr["cylinder_centers"][i, :m], arr["cylinder_radii"][i, :m] = s.cylinder_centers, s.cylinder_radii
        arr["cylinder_heights"][i, :m], arr["cylinder_quaternions"][i, :m] = s.cylinder_heights, s.cylinder_quats
        arr["num_cylinders"][i] = m
    str_dt = h5py.string_dtype()
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # h5py opens files by name: write a temporary name, then os.replace it (atomic).
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=str(path.parent))
    os.close(fd)
    try:
        with h5py.File(tmp, "w") as h:
            h.attrs["format"] = "socdiff.problem_set/1"
            for k, v in arr.items():  # gzip: the padded obstacle arrays are mostly zeros (`data.testsets` too)
                h.create_dataset(k, data=v, compression="gzip", compression_opts=6)
            for k, vals in (
                ("scene_type", [s.scene_type for s in specs]),
                ("problem_type", [s.problem_type for s in specs]),
                ("extra", [json.dumps(s.extra) for s in specs]),
            ):
                h.create_dataset(k, data=np.array(vals, dtype=object), dtype=str_dt)
        os.chmod(tmp, _umask_mode())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _load_problem_set_hdf5(path) -> list[ProblemSpec]:
    import h5py

    try:
        h = h5py.File(path, "r")
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    except OSError as exc:
        raise InputError(f"{path}: not a readable HDF5 file ({exc})") from None
    with h:
        need = ["start", "goal_position", "goal_quat_wxyz", "goal_q", "has_goal_q", "target_center", "target_dims", "target_quat", "negative_center", "negative_dims", "negative_quat", "num_negative", "cuboid_centers", "cuboid_dims", "cuboid_quaternions", "num_cuboids", "cylinder_centers", "cylinder_radii", "cylinder_heights", "cylinder_quaternions", "num_cylinders", "scene_type", "problem_type", "extra"]
        for k in need:
            if k not in h or not isinstance(h[k], h5py.Dataset):
                raise InputError(f"{_where(path, k)}: missing dataset")
        try:
            a = {k: h[k][()] for k in need}
        except (OSError, ValueError, TypeError) as exc:  # a torn file opens, then fails on read
            raise InputError(f"{path}: cannot read the datasets (truncated?): {exc}") from None
    P = np.shape(a["start"])[0] if np.ndim(a["start"]) else 0
    bad = [k for k in need if np.ndim(a[k]) < 1 or np.shape(a[k])[0] != P]
    if bad:
        raise InputError(f"{_where(path, bad[0])}: {np.shape(a[bad[0]])[:1]} rows, 'start' has {P}")
    try:
        return _specs_from_arrays(a, P, path)
    except (IndexError, ValueError, TypeError) as exc:  # counts or paddings that do not fit the arrays
        raise InputError(f"{path}: inconsistent problem-set arrays ({type(exc).__name__}: {exc})") from None


def _specs_from_arrays(a: dict, P: int, path) -> list[ProblemSpec]:
    specs = []
    for i in range(P):
        n, m, k = int(a["num_cuboids"][i]), int(a["num_cylinders"][i]), int(a["num_negative"][i])
        for count, value, arr in (("num_cuboids", n, "cuboid_centers"), ("num_cylinders", m, "cylinder_centers"),
                                  ("num_negative", k, "negative_center")):
            if not 0 <= value <= np.shape(a[arr])[1]:
                raise InputError(f"{_where(path, f'{count}[{i}]')}: {value} is not in [0, {np.shape(a[arr])[1]}]")
        dec = lambda v: v.decode() if isinstance(v, bytes) else str(v)
        try:
            extra = json.loads(dec(a["extra"][i]))
        except json.JSONDecodeError as exc:
            raise InputError(f"{_where(path, f'extra[{i}]')}: not valid JSON ({exc})") from None
        spec = ProblemSpec(
            scene_type=dec(a["scene_type"][i]),
            problem_type=dec(a["problem_type"][i]),
            start=a["start"][i],
            goal_position=a["goal_position"][i],
            goal_quat_wxyz=a["goal_quat_wxyz"][i],
            goal_q=a["goal_q"][i] if a["has_goal_q"][i] else None,
            target_volume=Box(a["target_center"][i], a["target_dims"][i], a["target_quat"][i]),
            negative_volumes=tuple(
                Box(a["negative_center"][i, j], a["negative_dims"][i, j], a["negative_quat"][i, j]) for j in range(k)
            ),
            cuboid_centers=a["cuboid_centers"][i, :n],
            cuboid_dims=a["cuboid_dims"][i, :n],
            cuboid_quats=a["cuboid_quaternions"][i, :n],
            cylinder_centers=a["cylinder_centers"][i, :m],
            cylinder_radii=a["cylinder_radii"][i, :m],
            cylinder_heights=a["cylinder_heights"][i, :m],
            cylinder_quats=a["cylinder_quaternions"][i, :m],
            extra=extra,
        )
        specs.append(validate_spec(spec, f"{path}: problem {i}"))
    return specs


# ----------------------------------------------------------------------------- pytrees


def _cuboid_keep(dims: np.ndarray) -> np.ndarray:
    """(n,) True where a cuboid has positive volume (zero-thickness shelves are dropped)."""
    return np.all(dims > 0, axis=-1) if dims.size else np.zeros((dims.shape[0],), bool)


def _cylinder_keep(radii: np.ndarray, heights: np.ndarray) -> np.ndarray:
    return (radii > 0) & (heights > 0)


def filtered_obstacles(spec: ProblemSpec) -> dict:
    """The spec's obstacles with zero-volume primitives removed (numpy, unpadded)."""
    kc = _cuboid_keep(spec.cuboid_dims)
    ky = _cylinder_keep(spec.cylinder_radii, spec.cylinder_heights)
    return {
        "cuboid_centers": spec.cuboid_centers[kc],
        "cuboid_dims": spec.cuboid_dims[kc],
        "cuboid_quats": spec.cuboid_quats[kc],
        "cylinder_centers": spec.cylinder_centers[ky],
        "cylinder_radii": spec.cylinder_radii[ky],
        "cylinder_heights": spec.cylinder_heights[ky],
        "cylinder_quats": spec.cylinder_quats[ky],
    }


def _pad(a: np.ndarray, n: int, fill=0.0) -> np.ndarray:
    out = np.full((n,) + a.shape[1:], fill, dtype=np.float64)
    out[: a.shape[0]] = a
    return out


def _scene_arrays(spec: ProblemSpec, dtype=np.float32):
    """`scene_from_spec`'s Scene with numpy leaves (the host side of one transfer)."""
    from socdiff_jax.scene.types import Scene

    ob = filtered_obstacles(spec)
    n, m = ob["cuboid_centers"].shape[0], ob["cylinder_centers"].shape[0]
    if n > MAX_CUBOIDS:
        raise InputError(f"field 'obstacles.cuboids': {n} cuboids of positive volume, more than MAX_CUBOIDS={MAX_CUBOIDS}")
    if m > MAX_CYLINDERS:
        raise InputError(f"field 'obstacles.cylinders': {m} cylinders of positive volume, more than MAX_CYLINDERS={MAX_CYLINDERS}")
    quat_pad = lambda q, k: np.concatenate([q, np.tile(_IDENTITY_QUAT, (k - q.shape[0], 1))])
    j = lambda a: np.asarray(a, dtype=dtype)
    return Scene(
        cuboid_center=j(_pad(ob["cuboid_centers"], MAX_CUBOIDS)),
        cuboid_dims=j(_pad(ob["cuboid_dims"], MAX_CUBOIDS)),
        cuboid_quat=j(quat_pad(ob["cuboid_quats"], MAX_CUBOIDS)),
        cuboid_mask=np.arange(MAX_CUBOIDS) < n,
        cylinder_center=j(_pad(ob["cylinder_centers"], MAX_CYLINDERS)),
        cylinder_radius=j(_pad(ob["cylinder_radii"], MAX_CYLINDERS)),
        cylinder_height=j(_pad(ob["cylinder_heights"], MAX_CYLINDERS)),
        cylinder_quat=j(quat_pad(ob["cylinder_quats"], MAX_CYLINDERS)),
        cylinder_mask=np.arange(MAX_CYLINDERS) < m,
    )


def scene_from_spec(spec: ProblemSpec, dtype=np.float32):
    """The padded `Scene` pytree of a spec's obstacles (zero-volume primitives masked out).

    The leaves are cast on the host and sent in one `jax.device_put`: `jnp.asarray(a, dtype)` per leaf dispatched
    a conversion on the device each (about 2 ms of a plan's host work on a CPU, more behind a GPU's launches).
    """
    import jax

    return jax.device_put(_scene_arrays(spec, dtype))


def to_problem(spec: ProblemSpec, dtype=np.float32):
    """The padded `Problem` pytree of a spec (InputError if it exceeds the padding), its leaves cast on the host
    and sent in one `jax.device_put` (as `scene_from_spec`)."""
    import jax

    return jax.device_put(problem_arrays(spec, dtype))


def problem_arrays(spec: ProblemSpec, dtype=np.float32):
    """`to_problem`'s Problem with numpy leaves, on the host: what the planner reads there (the obstacles' boxes,
    the MuJoCo scene, the IK target), so that a plan sends to the device only what its compiled programs take."""
    from socdiff_jax.scene.types import Problem, Volume

    spec = validate_spec(spec)
    k = len(spec.negative_volumes)
    if k > MAX_NEGATIVE_VOLUMES:
        raise InputError(f"field 'negative_volumes': {k} volumes, more than MAX_NEGATIVE_VOLUMES={MAX_NEGATIVE_VOLUMES}")
    j = lambda a: np.asarray(a, dtype=dtype)
    neg_c = np.zeros((MAX_NEGATIVE_VOLUMES, 3))
    neg_d = np.zeros((MAX_NEGATIVE_VOLUMES, 3))
    neg_q = np.tile(_IDENTITY_QUAT, (MAX_NEGATIVE_VOLUMES, 1))
    for i, b in enumerate(spec.negative_volumes):
        neg_c[i], neg_d[i], neg_q[i] = b.center, b.dims, b.quat_wxyz
    tv = spec.target_volume
    return Problem(
        scene=_scene_arrays(spec, dtype),
        start=j(spec.start),
        goal_q=j(spec.goal_q if spec.goal_q is not None else np.zeros(7)),
        has_goal_q=np.asarray(spec.goal_q is not None),
        goal_position=j(spec.goal_position),
        goal_quat=j(spec.goal_quat_wxyz),
        target_volume=Volume(center=j(tv.center), dims=j(tv.dims), quat=j(tv.quat_wxyz), mask=np.asarray(True)),
        negative_volumes=Volume(
            center=j(neg_c), dims=j(neg_d), quat=j(neg_q), mask=np.arange(MAX_NEGATIVE_VOLUMES) < k
        ),
        scene_type=np.asarray(SCENE_TYPES.index(spec.scene_type), dtype=np.int32),
        problem_type=np.asarray(PROBLEM_TYPES.index(spec.problem_type), dtype=np.int32),
    )


def stack_problems(problems: Sequence) -> Any:
    """Stack Problem pytrees (or ProblemSpecs) along a new leading P axis."""
    import jax
    import jax.numpy as jnp

    if not problems:
        raise ValueError("stack_problems: empty list")
    problems = [to_problem(p) if isinstance(p, ProblemSpec) else p for p in problems]
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *problems)


# ----------------------------------------------------------------------------- trajectories


def load_trajectory(path) -> np.ndarray:
    """Read a `socdiff.trajectory/1` JSON file -> waypoints (H, 7) float64."""
    d = read_json(path)
    if not isinstance(d, dict):
        raise InputError(f"{path}: expected a JSON object")
    fmt = d.get("format")
    if fmt != TRAJECTORY_FORMAT:
        raise InputError(f"{_where(path, 'format')}: {fmt!r} is not {TRAJECTORY_FORMAT!r}")
    if "waypoints" not in d:
        raise InputError(f"{_where(path, 'waypoints')}: missing")
    w = _array(d["waypoints"], (-1, 7), str(path), "waypoints")
    if w.shape[0] < 1:
        raise InputError(f"{_where(path, 'waypoints')}: empty")
    return w


def save_trajectory(path, waypoints, **meta) -> None:
    """Write waypoints (H, 7) and JSON-serialisable metadata as `socdiff.trajectory/1`, atomically."""
    w = np.asarray(waypoints, dtype=np.float64)
    if w.ndim != 2 or w.shape[1] != 7:
        raise ValueError(f"save_trajectory: waypoints must be (H, 7), got {w.shape}")
    if not np.all(np.isfinite(w)):
        raise ValueError("save_trajectory: waypoints contain NaN or inf")
    for k in ("format", "waypoints"):
        if k in meta:
            raise ValueError(f"save_trajectory: metadata may not set {k!r}")
    d = {"format": TRAJECTORY_FORMAT, "waypoints": w.tolist()}
    d.update({k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in meta.items()})
    text = json.dumps(d)
    atomic_write(path, lambda f: f.write(text + "\n"))
