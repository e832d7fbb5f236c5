"""Import of M-pi-nets HDF5 training files and test pickles (written here in the same layouts)."""
import dataclasses
import os
import pickle
import sys
import types

import h5py
import numpy as np
import pytest

from socdiff_jax.cli import InputError
from socdiff_jax.robot import panda
from socdiff_jax.scene import io, mpinets_import

LO, HI = panda.JOINT_LIMITS[:, 0], panda.JOINT_LIMITS[:, 1]


def _unit(rng, shape):
    q = rng.normal(size=shape + (4,))
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def test_hdf5_training_layout(tmp_path):
    rng = np.random.default_rng(0)
    N, C, Y = 4, 6, 3
    dims = rng.uniform(0.05, 0.4, (N, C, 3))
    dims[:, 4:] = 0.0  # padding rows
    quats = _unit(rng, (N, C))
    quats[:, 4:] = 0.0  # padding with zero quaternions: must be dropped, not rejected
    radii = rng.uniform(0.02, 0.1, (N, Y, 1))
    radii[:, 2] = 0.0
    sols = rng.uniform(LO, HI, (N, 50, 7))
    sols[1, 0, 0] = HI[0] + 5e-4  # the experts' +-1e-3 limit slack: clipped back in on import
    path = tmp_path / "train.hdf5"
    with h5py.File(path, "w") as f:
        f["cuboid_centers"] = rng.uniform(-1, 1, (N, C, 3))
        f["cuboid_dims"] = dims
        f["cuboid_quaternions"] = quats
        f["cylinder_centers"] = rng.uniform(-1, 1, (N, Y, 3))
        f["cylinder_radii"] = radii
        f["cylinder_heights"] = rng.uniform(0.05, 0.3, (N, Y, 1))
        f["cylinder_quaternions"] = _unit(rng, (N, Y))
        f["global_solutions"] = sols
        centers = f["cuboid_centers"][()]
    out = mpinets_import.load_mpinets_hdf5(path, indices=[3, 1, 3])
    assert len(out) == 3
    import jax.numpy as jnp

    from socdiff_jax.robot.kinematics import frame_pose, load_robot

    for (spec, w), row in zip(out, (3, 1, 3)):
        np.testing.assert_array_equal(w, sols[row])
        np.testing.assert_array_equal(spec.start, np.clip(sols[row, 0], LO, HI))
        np.testing.assert_array_equal(spec.goal_q, sols[row, -1])
        T = np.asarray(frame_pose(load_robot(), jnp.asarray(sols[row, -1]), "right_gripper"), np.float64)
        np.testing.assert_allclose(spec.goal_position, T[:3, 3], atol=1e-5)
        assert spec.num_cuboids == 4 and spec.num_cylinders == 2
        np.testing.assert_array_equal(spec.cuboid_centers, centers[row, :4])
        np.testing.assert_array_equal(spec.cylinder_radii, radii[row, :2, 0])
        assert spec.extra["mpinets"]["row"] == row
    with pytest.raises(InputError, match="hybrid_solutions"):
        mpinets_import.load_mpinets_hdf5(path, solutions="hybrid_solutions")


# --- fake geometrout / pyquaternion / mpinets classes, registered under the real module
# names only while the test pickle is written (test-only), then removed again.


class Quaternion:
    def __init__(self, wxyz):
        self.q = np.asarray(wxyz, dtype=np.float64)


class SO3:
    def __init__(self, wxyz):
        self._quat = Quaternion(wxyz)


class SE3:
    def __init__(self, xyz, wxyz):
        self._xyz = np.asarray(xyz, dtype=np.float64)
        self._so3 = SO3(wxyz)


class Cuboid:
    def __init__(self, center, dims, quaternion):
        self._pose = SE3(center, quaternion)
        self._dims = np.asarray(dims, dtype=np.float64)


class Cylinder:
    def __init__(self, center, radius, height, quaternion):
        self._pose = SE3(center, quaternion)
        self._radius = float(radius)
        self._height = float(height)


@dataclasses.dataclass
class PlanningProblem:
    target: SE3
    target_volume: Cuboid
    q0: np.ndarray
    obstacles: list
    obstacle_point_cloud: np.ndarray = None
    target_negative_volumes: list = dataclasses.field(default_factory=list)


FAKES = {
    "pyquaternion": [Quaternion],
    "geometrout.transform": [SO3, SE3],
    "geometrout.primitive": [Cuboid, Cylinder],
    "mpinets.types": [PlanningProblem],
}


def _dump_with_fakes(obj, protocol):
    saved = {}
    try:
        for parent in ("geometrout", "mpinets"):  # parent packages must import too
            saved[parent] = sys.modules.get(parent)
            sys.modules[parent] = types.ModuleType(parent)
        for mod_name, classes in FAKES.items():
            saved[mod_name] = sys.modules.get(mod_name)
            mod = types.ModuleType(mod_name)
            for cls in classes:
                cls.__module__ = mod_name
                setattr(mod, cls.__name__, cls)
            sys.modules[mod_name] = mod
        return pickle.dumps(obj, protocol=protocol)
    finally:
        for mod_name, old in saved.items():
            if old is None:
                sys.modules.pop(mod_name, None)
            else:
                sys.modules[mod_name] = old
        for classes in FAKES.values():
            for cls in classes:
                cls.__module__ = __name__


def _problem(rng, with_cylinder=True):
    obstacles = [Cuboid(rng.uniform(-1, 1, 3), rng.uniform(0.05, 0.3, 3), _unit(rng, ())) for _ in range(3)]
    obstacles.append(Cuboid([0.5, 0.0, 0.4], [0.3, 0.6, 0.0], [1, 0, 0, 0]))  # removed shelf
    if with_cylinder:
        obstacles.append(Cylinder(rng.uniform(-1, 1, 3), 0.05, 0.2, _unit(rng, ())))
    return PlanningProblem(
        target=SE3(rng.uniform(-1, 1, 3), _unit(rng, ())),
        target_volume=Cuboid(rng.uniform(-1, 1, 3), [0.2, 0.3, 0.25], _unit(rng, ())),
        q0=rng.uniform(LO, HI),
        obstacles=obstacles,
        obstacle_point_cloud=rng.normal(size=(10, 3)),
        target_negative_volumes=[Cuboid(rng.uniform(-1, 1, 3), [0.1, 0.1, 0.1], [1, 0, 0, 0])],
    )


@pytest.mark.parametrize("protocol", [0, 2, pickle.HIGHEST_PROTOCOL])
def test_test_pickle_layout(tmp_path, protocol):
    rng = np.random.default_rng(protocol)
    data = {
        "cubby": {"task_oriented": [_problem(rng), _problem(rng, False)], "neutral_goal": [_problem(rng)]},
        "dresser": {"neutral_start": [_problem(rng)]},
    }
    path = tmp_path / "test.pkl"
    path.write_bytes(_dump_with_fakes(data, protocol))
    assert "geometrout.primitive" not in sys.modules or not hasattr(sys.modules["geometrout.primitive"], "Cuboid") \
        or sys.modules["geometrout.primitive"].Cuboid is not Cuboid
    specs = mpinets_import.load_mpinets_pickle(path)
    flat = [(s, t, pp) for s, by in data.items() for t, lst in by.items() for pp in lst]
    assert len(specs) == len(flat)
    for spec, (st, pt, pp) in zip(specs, flat):
        assert (spec.scene_type, spec.problem_type) == (st, pt)
        np.testing.assert_array_equal(spec.start, pp.q0)
        np.testing.assert_array_equal(spec.goal_position, pp.target._xyz)
        np.testing.assert_allclose(spec.goal_quat_wxyz, pp.target._so3._quat.q, atol=1e-12)
        cubs = [o for o in pp.obstacles if isinstance(o, Cuboid) and np.all(o._dims > 0)]
        assert spec.num_cuboids == len(cubs) == 3  # zero-volume shelf dropped
        np.testing.assert_array_equal(spec.cuboid_dims, np.array([o._dims for o in cubs]))
        np.testing.assert_array_equal(spec.cuboid_centers, np.array([o._pose._xyz for o in cubs]))
        assert spec.num_cylinders == sum(isinstance(o, Cylinder) for o in pp.obstacles)
        np.testing.assert_array_equal(spec.target_volume.dims, pp.target_volume._dims)
        assert len(spec.negative_volumes) == 1
        # And the spec survives our own format.
        assert io.spec_to_dict(io.spec_from_dict(io.spec_to_dict(spec))) == io.spec_to_dict(spec)


class _Evil:
    def __init__(self, path):
        self.path = path

    def __reduce__(self):
        return (os.system, (f"touch {self.path}",))


def test_restricted_unpickler_refuses_other_globals(tmp_path):
    marker = tmp_path / "pwned"
    path = tmp_path / "evil.pkl"
    path.write_bytes(pickle.dumps({"cubby": {"task_oriented": [_Evil(marker)]}}))
    with pytest.raises(InputError, match="refusing to load global"):
        mpinets_import.load_mpinets_pickle(path)
    assert not marker.exists()
    path.write_bytes(pickle.dumps(eval))  # builtins.eval
    with pytest.raises(InputError, match="builtins.eval"):
        mpinets_import.restricted_load(path)
    path.write_bytes(pickle.dumps({"kitchen": {}}))
    with pytest.raises(InputError, match="unknown scene type"):
        mpinets_import.load_mpinets_pickle(path)
