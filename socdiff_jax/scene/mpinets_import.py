"""Import real M-pi-nets files (for users who have them) into `ProblemSpec`s.

Two layouts:
- HDF5 training files: datasets `cuboid_centers` (N, C, 3), `cuboid_dims` (N, C, 3),
  `cuboid_quaternions` (N, C, 4, wxyz), `cylinder_centers` (N, Y, 3), `cylinder_radii`
  (N, Y) or (N, Y, 1), `cylinder_heights` (same), `cylinder_quaternions` (N, Y, 4) and
  `global_solutions` / `hybrid_solutions` (N, 50, 7). Start = first waypoint, goal q =
  last waypoint, goal pose = its right_gripper FK. Zero-volume (padding, removed-shelf)
  primitives are dropped.
- Test pickles: dict scene type -> problem type -> list of `PlanningProblem` holding
  geometrout `Cuboid` / `Cylinder` and `SE3` objects. They are read by
  `RestrictedUnpickler`, whose `find_class` builds inert stand-in classes for exactly
  those names (plus numpy's array reconstructors); every other global is refused, so a
  hostile pickle cannot import or call anything.
"""
from __future__ import annotations

import pathlib
import pickle
from typing import Any

import numpy as np

from socdiff_jax.cli import InputError
from socdiff_jax.scene import io
from socdiff_jax.scene.io import Box, ProblemSpec
from socdiff_jax.scene.types import PROBLEM_TYPES, SCENE_TYPES

SOLUTION_KEYS = ("global_solutions", "hybrid_solutions")
_IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])


# ----------------------------------------------------------------------------- HDF5


def _squeeze_last(a: np.ndarray) -> np.ndarray:
    return a[..., 0] if a.ndim == 3 and a.shape[-1] == 1 else a


#: How far outside the joint limits an imported endpoint may be and still be clipped in.
LIMIT_SLACK = 1e-3


def _clip_near_limits(q: np.ndarray, source: str, field: str) -> np.ndarray:
    from socdiff_jax.robot import panda

    lo, hi = panda.JOINT_LIMITS[:, 0], panda.JOINT_LIMITS[:, 1]
    if np.any(q < lo - LIMIT_SLACK) or np.any(q > hi + LIMIT_SLACK):
        return q  # far outside: leave it for validation to report
    return np.clip(q, lo, hi)


def load_mpinets_hdf5(
    path,
    *,
    solutions: str = "global_solutions",
    scene_type: str = "tabletop",
    problem_type: str = "task_oriented",
    indices=None,
) -> list[tuple[ProblemSpec, np.ndarray]]:
    """M-pi-nets training HDF5 -> [(ProblemSpec, waypoints (50, 7))] for the chosen rows.

    The training files do not record scene or problem types: `scene_type` / `problem_type`
    are stamped on every spec, and extra["mpinets"] records the source row.
    """
    import h5py

    path = pathlib.Path(path)
    if solutions not in SOLUTION_KEYS:
        raise ValueError(f"solutions must be one of {SOLUTION_KEYS}, got {solutions!r}")
    try:
        f = h5py.File(path, "r")
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    except OSError as exc:
        raise InputError(f"{path}: not a readable HDF5 file ({exc})") from None
    need = (
        "cuboid_centers",
        "cuboid_dims",
        "cuboid_quaternions",
        "cylinder_centers",
        "cylinder_radii",
        "cylinder_heights",
        "cylinder_quaternions",
        solutions,
    )
    with f:
        for k in need:
            if k not in f:
                raise InputError(f"{path}: field '{k}': missing dataset (have {sorted(f.keys())})")
        n = f[solutions].shape[0]
        rows = np.arange(n) if indices is None else np.asarray(indices, dtype=np.int64)
        if rows.size and (rows.min() < 0 or rows.max() >= n):
            raise InputError(f"{path}: field '{solutions}': row indices outside [0, {n})")
        # h5py fancy indexing wants strictly increasing indices: read unique rows, then expand.
        uniq, inverse = np.unique(rows, return_inverse=True)
        data = {k: np.asarray(f[k][uniq] if rows.size else f[k][:0])[inverse] for k in need}
    traj = data[solutions]
    if traj.ndim != 3 or traj.shape[2] != 7:
        raise InputError(f"{path}: field '{solutions}': expected shape (N, H, 7), got {traj.shape}")
    out = []
    for r, row in enumerate(rows):
        src = f"{path}: row {int(row)}"
        w = np.asarray(traj[r], dtype=np.float64)
        cd = np.asarray(data["cuboid_dims"][r], dtype=np.float64)
        kc = np.all(cd > 0, axis=-1)
        radii = _squeeze_last(np.asarray(data["cylinder_radii"][r : r + 1], dtype=np.float64))[0]
        heights = _squeeze_last(np.asarray(data["cylinder_heights"][r : r + 1], dtype=np.float64))[0]
        radii, heights = radii.reshape(-1), heights.reshape(-1)
        ky = (radii > 0) & (heights > 0)
        pos, quat = io.right_gripper_pose(w[-1])
        # The experts planned with limits +- 1e-3 (OMPL): clip the endpoints that far out back in.
        start, goal = (_clip_near_limits(w[0], src, "start"), _clip_near_limits(w[-1], src, "goal"))
        spec = ProblemSpec(
            scene_type=scene_type,
            problem_type=problem_type,
            start=start,
            goal_position=pos,
            goal_quat_wxyz=quat,
            goal_q=goal,
            target_volume=io.default_target_volume(pos, quat),
            cuboid_centers=np.asarray(data["cuboid_centers"][r], dtype=np.float64)[kc],
            cuboid_dims=cd[kc],
            cuboid_quats=np.asarray(data["cuboid_quaternions"][r], dtype=np.float64)[kc],
            cylinder_centers=np.asarray(data["cylinder_centers"][r], dtype=np.float64)[ky],
            cylinder_radii=radii[ky],
            cylinder_heights=heights[ky],
            cylinder_quats=np.asarray(data["cylinder_quaternions"][r], dtype=np.float64)[ky],
            extra={"mpinets": {"source": str(path), "row": int(row), "solutions": solutions}},
        )
        out.append((io.validate_spec(spec, src), w))
    return out


# ----------------------------------------------------------------------------- pickles


class StandIn:
    """Inert stand-in for a pickled class: keeps constructor args and state, runs no code."""

    _qualname = "StandIn"

    def __init__(self, *args, **kwargs):
        self._args, self._kwargs = args, kwargs

    def __setstate__(self, state):
        # State is either a dict or (dict, slots dict); never call anything from it.
        if isinstance(state, tuple) and len(state) == 2 and all(isinstance(s, (dict, type(None))) for s in state):
            merged = dict(state[0] or {})
            merged.update(state[1] or {})
            state = merged
        if isinstance(state, dict):
            self.__dict__.update(state)
        else:
            self.__dict__["_state"] = state

    def __repr__(self):
        return f"<stand-in {self._qualname} {sorted(k for k in self.__dict__ if not k.startswith('__'))}>"


#: (module prefix, class name) pairs a test pickle may reference.
ALLOWED_CLASSES = {
    ("geometrout.primitive", "Cuboid"),
    ("geometrout.primitive", "Cylinder"),
    ("geometrout.primitive", "Sphere"),
    ("geometrout.primitive.cuboid", "Cuboid"),
    ("geometrout.primitive.cylinder", "Cylinder"),
    ("geometrout.primitive.sphere", "Sphere"),
    ("geometrout.transform", "SE3"),
    ("geometrout.transform", "SO3"),
    ("geometrout.transform.se3", "SE3"),
    ("geometrout.transform.so3", "SO3"),
    ("pyquaternion", "Quaternion"),
    ("pyquaternion.quaternion", "Quaternion"),
    ("mpinets.types", "PlanningProblem"),
}
_STANDINS: dict[tuple[str, str], type] = {}


def _standin(module: str, name: str) -> type:
    key = (module, name)
    if key not in _STANDINS:
        _STANDINS[key] = type(name, (StandIn,), {"_qualname": f"{module}.{name}", "__module__": __name__})
    return _STANDINS[key]


def _safe_reconstructor(cls, base, state):
    """copyreg._reconstructor restricted to stand-ins over `object` (protocol 0/1 pickles)."""
    if not (isinstance(cls, type) and issubclass(cls, StandIn)) or base is not object:
        raise pickle.UnpicklingError("copyreg._reconstructor allowed only for stand-in classes")
    obj = object.__new__(cls)
    if state is not None:
        obj.__setstate__(state)
    return obj


class RestrictedUnpickler(pickle.Unpickler):
    """Unpickler that resolves only ALLOWED_CLASSES (as stand-ins) and numpy array builders."""

    def find_class(self, module, name):
        # Protocols 0-2 may spell the Python 2 names (the base find_class maps them; we must too).
        module = {"copy_reg": "copyreg", "__builtin__": "builtins"}.get(module, module)
        if (module, name) in ALLOWED_CLASSES:
            return _standin(module, name)
        if module in ("numpy.core.multiarray", "numpy._core.multiarray") and name in ("_reconstruct", "scalar"):
            from numpy._core import multiarray  # the real, side-effect free array builders

            return getattr(multiarray, name)
        if module == "numpy" and name in ("ndarray", "dtype"):
            return getattr(np, name)
        if module in ("numpy.core.numeric", "numpy._core.numeric") and name == "_frombuffer":
            from numpy._core import numeric

            return numeric._frombuffer
        if module == "copyreg" and name == "_reconstructor":
            return _safe_reconstructor
        if module == "builtins" and name == "object":
            return object
        if module == "_codecs" and name == "encode":  # protocol 0/1 spell bytes as encode(str, "latin1")
            import codecs

            return lambda text, encoding="utf-8": codecs.encode(text, "latin1" if encoding == "latin1" else "utf-8")
        raise pickle.UnpicklingError(f"refusing to load global {module}.{name} (not an M-pi-nets test-set class)")


def restricted_load(path) -> Any:
    """Unpickle a file with `RestrictedUnpickler` (InputError on refusal or corruption)."""
    path = pathlib.Path(path)
    try:
        with open(path, "rb") as f:
            return RestrictedUnpickler(f).load()
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    except (pickle.UnpicklingError, EOFError, AttributeError, ValueError, TypeError) as exc:
        raise InputError(f"{path}: cannot read M-pi-nets pickle ({exc})") from None
    except (OverflowError, MemoryError) as exc:  # a corrupt length field (BINBYTES8, BYTEARRAY8, ...)
        raise InputError(f"{path}: cannot read M-pi-nets pickle (corrupt length: {type(exc).__name__} {exc})") from None


def _attr(obj, names, what):
    d = getattr(obj, "__dict__", {})
    for n in names:
        if n in d:
            return d[n]
    kwargs = getattr(obj, "_kwargs", {}) or {}
    for n in names:
        if n in kwargs:
            return kwargs[n]
    raise KeyError(f"{what}: none of {names} in {sorted(d)}")


def _quat_of(obj) -> np.ndarray:
    """wxyz of a pyquaternion Quaternion / geometrout SO3 / plain array."""
    if isinstance(obj, StandIn):
        d = obj.__dict__
        for k in ("q", "_q", "wxyz", "_wxyz"):
            if k in d:
                return np.asarray(d[k], dtype=np.float64).reshape(4)
        for k in ("_quat", "quat", "_quaternion", "quaternion", "_so3", "so3"):
            if k in d:
                return _quat_of(d[k])
        raise KeyError(f"no quaternion in {obj!r}")
    return np.asarray(obj, dtype=np.float64).reshape(4)


def _pose_of(obj) -> tuple[np.ndarray, np.ndarray]:
    """(xyz, wxyz) of a geometrout SE3 stand-in."""
    xyz = np.asarray(_attr(obj, ("_xyz", "xyz", "pos", "_pos"), "SE3 position"), dtype=np.float64).reshape(3)
    q = _quat_of(_attr(obj, ("_so3", "so3", "_quat", "quaternion", "_quaternion"), "SE3 rotation"))
    return xyz, q


def _primitive_pose(obj):
    d = obj.__dict__
    if "_pose" in d or "pose" in d:
        return _pose_of(d.get("_pose", d.get("pose")))
    center = np.asarray(_attr(obj, ("_center", "center"), "primitive centre"), dtype=np.float64).reshape(3)
    try:
        q = _quat_of(_attr(obj, ("_quaternion", "quaternion", "_so3", "so3"), "primitive rotation"))
    except KeyError:
        q = _IDENTITY.copy()
    return center, q


def _cuboid_box(obj) -> Box:
    c, q = _primitive_pose(obj)
    dims = np.asarray(_attr(obj, ("_dims", "dims"), "cuboid dims"), dtype=np.float64).reshape(3)
    return Box(c, dims, q)


def planning_problem_to_spec(pp, scene_type: str, problem_type: str, source: str = "<pickle>") -> ProblemSpec:
    """One PlanningProblem stand-in -> validated ProblemSpec (zero-volume primitives dropped)."""
    try:
        q0 = np.asarray(_attr(pp, ("q0",), "q0"), dtype=np.float64).reshape(-1)[:7]
        pos, quat = _pose_of(_attr(pp, ("target",), "target"))
        tv = pp.__dict__.get("target_volume")
        target = _cuboid_box(tv) if tv is not None else io.default_target_volume(pos, quat)
        negs = tuple(_cuboid_box(v) for v in (pp.__dict__.get("target_negative_volumes") or []))
        cub, cyl = [], []
        for o in _attr(pp, ("obstacles",), "obstacles") or []:
            kind = type(o).__name__
            if kind == "Cuboid":
                b = _cuboid_box(o)
                if np.all(b.dims > 0):
                    cub.append(b)
            elif kind == "Cylinder":
                c, q = _primitive_pose(o)
                r = float(_attr(o, ("_radius", "radius"), "cylinder radius"))
                h = float(_attr(o, ("_height", "height"), "cylinder height"))
                if r > 0 and h > 0:
                    cyl.append((c, r, h, q))
            else:
                raise KeyError(f"unsupported obstacle {kind}")
    except KeyError as exc:
        raise InputError(f"{source}: {exc}") from None
    spec = ProblemSpec(
        scene_type=scene_type,
        problem_type=problem_type,
        start=q0,
        goal_position=pos,
        goal_quat_wxyz=quat,
        goal_q=None,
        target_volume=target,
        negative_volumes=negs,
        cuboid_centers=np.array([b.center for b in cub]).reshape(-1, 3),
        cuboid_dims=np.array([b.dims for b in cub]).reshape(-1, 3),
        cuboid_quats=np.array([b.quat_wxyz for b in cub]).reshape(-1, 4),
        cylinder_centers=np.array([c[0] for c in cyl]).reshape(-1, 3),
        cylinder_radii=np.array([c[1] for c in cyl], dtype=np.float64),
        cylinder_heights=np.array([c[2] for c in cyl], dtype=np.float64),
        cylinder_quats=np.array([c[3] for c in cyl]).reshape(-1, 4),
        extra={"mpinets": {"source": source}},
    )
    return io.validate_spec(spec, source)


#: M-pi-nets scene keys -> ours.
SCENE_ALIASES = {"tabletop": "tabletop", "cubby": "cubby", "merged_cubby": "merged_cubby", "dresser": "dresser"}


def load_mpinets_pickle(path) -> list[ProblemSpec]:
    """M-pi-nets test pickle (scene -> problem type -> [PlanningProblem]) -> ProblemSpecs, in file order."""
    data = restricted_load(path)
    if not isinstance(data, dict):
        raise InputError(f"{path}: expected a dict of scene types, got {type(data).__name__}")
    specs = []
    for scene_key, by_type in data.items():
        scene_type = SCENE_ALIASES.get(str(scene_key))
        if scene_type not in SCENE_TYPES:
            raise InputError(f"{path}: field '{scene_key}': unknown scene type (expected one of {SCENE_TYPES})")
        if not isinstance(by_type, dict):
            raise InputError(f"{path}: field '{scene_key}': expected a dict of problem types")
        for type_key, problems in by_type.items():
            if type_key not in PROBLEM_TYPES:
                raise InputError(f"{path}: field '{scene_key}.{type_key}': unknown problem type (expected one of {PROBLEM_TYPES})")
            for i, pp in enumerate(problems):
                specs.append(planning_problem_to_spec(pp, scene_type, type_key, f"{path}: {scene_key}.{type_key}[{i}]"))
    return specs
