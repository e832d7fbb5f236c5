"""Problem / trajectory file formats: round trips, validation messages, padding."""
import json
import os

import numpy as np
import pytest

from socdiff_jax.cli import InputError
from socdiff_jax.robot import panda
from socdiff_jax.scene import io
from socdiff_jax.scene.io import Box, ProblemSpec
from socdiff_jax.scene.types import MAX_CUBOIDS, MAX_NEGATIVE_VOLUMES
from json_edit import DELETE as _DELETE, set_path as _set  # shared by the input tests


def _unit(rng, n=None):
    q = rng.normal(size=(4,) if n is None else (n, 4))
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def random_spec(rng, n_cub=5, n_cyl=3, n_neg=2, goal_q=True, zero_volume=True) -> ProblemSpec:
    lo, hi = panda.JOINT_LIMITS[:, 0], panda.JOINT_LIMITS[:, 1]
    dims = rng.uniform(0.01, 0.5, (n_cub, 3))
    if zero_volume and n_cub:
        dims[0, 2] = 0.0  # a merged cubby's removed shelf
    return ProblemSpec(
        scene_type="cubby",
        problem_type="task_oriented",
        start=rng.uniform(lo, hi),
        goal_position=rng.uniform(-1, 1, 3),
        goal_quat_wxyz=_unit(rng),
        goal_q=rng.uniform(lo, hi) if goal_q else None,
        target_volume=Box(rng.uniform(-1, 1, 3), rng.uniform(0.05, 0.3, 3), _unit(rng)),
        negative_volumes=tuple(Box(rng.uniform(-1, 1, 3), rng.uniform(0.05, 0.3, 3), _unit(rng)) for _ in range(n_neg)),
        cuboid_centers=rng.uniform(-1, 1, (n_cub, 3)),
        cuboid_dims=dims,
        cuboid_quats=_unit(rng, n_cub),
        cylinder_centers=rng.uniform(-1, 1, (n_cyl, 3)),
        cylinder_radii=rng.uniform(0.02, 0.2, n_cyl),
        cylinder_heights=rng.uniform(0.02, 0.4, n_cyl),
        cylinder_quats=_unit(rng, n_cyl),
        extra={"note": "kept", "nested": {"a": [1, 2]}},
    )


def assert_spec_equal(a: ProblemSpec, b: ProblemSpec):
    assert (a.scene_type, a.problem_type) == (b.scene_type, b.problem_type)
    for f in ("start", "goal_position", "goal_quat_wxyz", "cuboid_centers", "cuboid_dims", "cuboid_quats",
              "cylinder_centers", "cylinder_radii", "cylinder_heights", "cylinder_quats"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)
    assert (a.goal_q is None) == (b.goal_q is None)
    if a.goal_q is not None:
        np.testing.assert_array_equal(a.goal_q, b.goal_q)
    for x, y in zip((a.target_volume,) + a.negative_volumes, (b.target_volume,) + b.negative_volumes):
        for f in ("center", "dims", "quat_wxyz"):
            np.testing.assert_array_equal(getattr(x, f), getattr(y, f))
    assert len(a.negative_volumes) == len(b.negative_volumes)
    assert a.extra == b.extra


def test_json_round_trip_exact(tmp_path):
    rng = np.random.default_rng(0)
    for goal_q in (True, False):
        spec = random_spec(rng, goal_q=goal_q)
        path = tmp_path / "p.json"
        io.save_problem(spec, path)
        back = io.load_problem(path)
        assert_spec_equal(spec, back)
        # Written text carries the documented keys and the unknown field, at top level.
        d = json.loads(path.read_text())
        assert d["format"] == "socdiff.problem/1" and d["note"] == "kept"
        assert set(d["goal"]) == ({"pose", "q"} if goal_q else {"pose"})
    assert [p.name for p in tmp_path.iterdir()] == ["p.json"]  # no temporary file left behind


@pytest.mark.parametrize("suffix", [".jsonl", ".h5"])
def test_problem_set_round_trip(tmp_path, suffix):
    rng = np.random.default_rng(1)
    specs = [random_spec(rng, n_cub=k, n_cyl=(k * 2) % 5, n_neg=k % 3, goal_q=bool(k % 2)) for k in range(1, 6)]
    path = tmp_path / f"set{suffix}"
    io.save_problem_set(specs, path)
    back = io.load_problem_set(path)
    assert len(back) == len(specs)
    for a, b in zip(specs, back):
        assert_spec_equal(a, b)
    if suffix == ".jsonl":
        lines = path.read_text().splitlines()
        assert len(lines) == len(specs) and all(json.loads(line)["format"] == "socdiff.problem/1" for line in lines)


def test_goal_from_configuration_matches_jax_fk(tmp_path):
    """A goal given only as q gets pose = right_gripper FK (checked against the JAX FK)."""
    import jax.numpy as jnp

    from socdiff_jax import transforms
    from socdiff_jax.robot.kinematics import frame_pose, load_robot

    q = panda.NEUTRAL + 0.1
    d = {"format": "socdiff.problem/1", "scene_type": "tabletop", "problem_type": "neutral_goal",
         "start": panda.NEUTRAL.tolist(), "goal": {"q": q.tolist()}}
    (tmp_path / "q.json").write_text(json.dumps(d))
    spec = io.load_problem(tmp_path / "q.json")
    T = np.asarray(frame_pose(load_robot(), jnp.asarray(q), "right_gripper"), dtype=np.float64)
    np.testing.assert_allclose(spec.goal_position, T[:3, 3], atol=1e-5)
    R = transforms.quat_to_rotmat(spec.goal_quat_wxyz)
    np.testing.assert_allclose(R, T[:3, :3], atol=2e-5)  # float32 JAX FK vs float64 numpy
    # Missing target volume: a 0.05 m cube at the goal pose.
    np.testing.assert_allclose(spec.target_volume.dims, 0.05)
    np.testing.assert_allclose(spec.target_volume.center, spec.goal_position)
    assert spec.num_cuboids == 0 and spec.negative_volumes == ()


def _base_dict():
    rng = np.random.default_rng(2)
    return io.spec_to_dict(random_spec(rng))




@pytest.mark.parametrize(
    "path, value, expect",
    [
        ("start", _DELETE, "'start': missing"),
        ("start", [0.0] * 6, "'start': expected shape 7"),
        ("start", [0.0, 0.0, 0.0, 0.5, 0.0, 1.0, 0.0], "'start': joint 4"),
        ("start", [float("nan")] + [0.0] * 6, "'start': contains NaN"),
        ("goal", {}, "'goal': needs"),
        ("goal.q", [0.0, 0.0, 0.0, -1.0, 0.0, 1.0, 9.0], "'goal.q': joint 7"),
        ("goal.pose.position", [0.0, 0.0], "'goal.pose.position': expected shape 3"),
        ("goal.pose.quaternion_wxyz", [1.01, 0.0, 0.0, 0.0], "'goal.pose.quaternion_wxyz': quaternion norm"),
        ("format", "socdiff.problem/2", "'format'"),
        ("scene_type", "kitchen", "'scene_type'"),
        ("problem_type", "free_space", "'problem_type'"),
        ("target_volume.dims", [0.1, -0.1, 0.1], "'target_volume.dims': negative"),
        ("negative_volumes.1.center", [0.0, float("inf"), 0.0], "'negative_volumes[1].center': contains NaN or inf"),
        ("obstacles.cuboids.2.dims", [0.1, 0.1], "'obstacles.cuboids[2].dims': expected shape 3"),
        ("obstacles.cuboids.1.quaternion_wxyz", [0.5, 0.0, 0.0, 0.0], "'obstacles.cuboids[1].quaternion_wxyz'"),
        ("obstacles.cylinders.0.radius", _DELETE, "'obstacles.cylinders[0].radius': missing"),
        ("obstacles.cylinders.1.height", -0.2, "'obstacles.cylinders[1].height': negative"),
        ("obstacles.cuboids", {"a": 1}, "'obstacles.cuboids': expected list"),
    ],
)
def test_malformed_problem_names_the_field(tmp_path, path, value, expect):
    d = _base_dict()
    _set(d, path, value)
    f = tmp_path / "bad.json"
    f.write_text(json.dumps(d))
    with pytest.raises(InputError) as exc:
        io.load_problem(f)
    assert expect in str(exc.value) and str(f) in str(exc.value), str(exc.value)


def test_near_unit_quaternion_is_normalised_and_bad_json_rejected(tmp_path):
    d = _base_dict()
    d["goal"]["pose"]["quaternion_wxyz"] = [1.0005, 0.0, 0.0, 0.0]
    (tmp_path / "a.json").write_text(json.dumps(d))
    spec = io.load_problem(tmp_path / "a.json")
    np.testing.assert_allclose(spec.goal_quat_wxyz, [1, 0, 0, 0], atol=1e-15)
    (tmp_path / "b.json").write_text("{not json")
    with pytest.raises(InputError, match="not valid JSON"):
        io.load_problem(tmp_path / "b.json")
    (tmp_path / "c.jsonl").write_text(json.dumps(d) + "\n" + json.dumps({**d, "start": [0.0]}) + "\n")
    with pytest.raises(InputError, match="line 2: field 'start'"):
        io.load_problem_set(tmp_path / "c.jsonl")
    with pytest.raises(InputError, match="no such file"):
        io.load_problem(tmp_path / "missing.json")


def test_failed_save_keeps_old_file(tmp_path):
    rng = np.random.default_rng(3)
    good = random_spec(rng)
    path = tmp_path / "p.json"
    io.save_problem(good, path)
    before = path.read_bytes()
    bad = good.replace(start=np.full(7, np.nan))
    with pytest.raises(InputError):
        io.save_problem(bad, path)
    assert path.read_bytes() == before
    assert os.listdir(tmp_path) == ["p.json"]


def test_to_problem_masks_zero_volume_and_pads():
    rng = np.random.default_rng(4)
    spec = random_spec(rng, n_cub=6, n_cyl=3, n_neg=3)
    cyl_r = spec.cylinder_radii.copy()
    cyl_r[1] = 0.0
    spec = spec.replace(cylinder_radii=cyl_r)
    p = io.to_problem(spec)
    mask = np.asarray(p.scene.cuboid_mask)
    assert mask.shape == (MAX_CUBOIDS,) and mask.sum() == 5 and mask[:5].all()
    # The zero-height cuboid (index 0) is gone; the rest keep their order.
    np.testing.assert_allclose(np.asarray(p.scene.cuboid_center)[:5], spec.cuboid_centers[1:], rtol=1e-6)
    assert np.all(np.asarray(p.scene.cuboid_dims)[mask] > 0) and np.all(np.asarray(p.scene.cuboid_dims)[~mask] == 0)
    cm = np.asarray(p.scene.cylinder_mask)
    assert cm.sum() == 2
    np.testing.assert_allclose(np.asarray(p.scene.cylinder_radius)[:2], cyl_r[[0, 2]], rtol=1e-6)
    nm = np.asarray(p.negative_volumes.mask)
    assert nm.shape == (MAX_NEGATIVE_VOLUMES,) and nm.sum() == 3
    assert bool(p.has_goal_q) and int(p.scene_type) == 1 and int(p.problem_type) == 0
    stacked = io.stack_problems([p, io.to_problem(random_spec(rng, goal_q=False))])
    assert stacked.start.shape == (2, 7) and stacked.scene.cuboid_center.shape == (2, MAX_CUBOIDS, 3)
    assert np.asarray(stacked.has_goal_q).tolist() == [True, False]


def test_problem_arrays_are_to_problems_leaves_on_the_host():
    import jax

    rng = np.random.default_rng(11)
    for goal_q in (True, False):
        spec = random_spec(rng, goal_q=goal_q)
        host, dev = io.problem_arrays(spec), io.to_problem(spec)
        leaves_h, tree_h = jax.tree_util.tree_flatten(host)
        leaves_d, tree_d = jax.tree_util.tree_flatten(dev)
        assert tree_h == tree_d
        for a, b in zip(leaves_h, leaves_d):
            assert isinstance(a, np.ndarray) and isinstance(b, jax.Array)
            assert a.dtype == b.dtype and a.shape == b.shape
            np.testing.assert_array_equal(a, np.asarray(b))
    # the cast is the one jnp.asarray made before (float64 spec -> float32, rounded to nearest)
    np.testing.assert_array_equal(io.problem_arrays(spec).start, np.float32(spec.start))


def test_to_problem_rejects_too_many_primitives():
    rng = np.random.default_rng(5)
    spec = random_spec(rng, n_cub=MAX_CUBOIDS + 1, zero_volume=False)
    with pytest.raises(InputError, match="obstacles.cuboids"):
        io.to_problem(spec)
    # 41 listed but one of zero volume: fits after filtering.
    spec = random_spec(rng, n_cub=MAX_CUBOIDS + 1, zero_volume=True)
    assert int(np.asarray(io.to_problem(spec).scene.cuboid_mask).sum()) == MAX_CUBOIDS
    with pytest.raises(InputError, match="negative_volumes"):
        io.to_problem(random_spec(rng, n_neg=MAX_NEGATIVE_VOLUMES + 1))


def test_trajectory_round_trip_and_errors(tmp_path):
    rng = np.random.default_rng(6)
    w = rng.uniform(-1, 1, (50, 7))
    io.save_trajectory(tmp_path / "t.json", w, planner="test", cost=np.array([1.5]))
    np.testing.assert_array_equal(io.load_trajectory(tmp_path / "t.json"), w)
    d = json.loads((tmp_path / "t.json").read_text())
    assert d["planner"] == "test" and d["cost"] == [1.5] and d["format"] == "socdiff.trajectory/1"
    d["waypoints"][3] = [0.0] * 6
    (tmp_path / "bad.json").write_text(json.dumps(d))
    with pytest.raises(InputError, match="'waypoints'"):
        io.load_trajectory(tmp_path / "bad.json")
    with pytest.raises(ValueError):
        io.save_trajectory(tmp_path / "x.json", w[:, :6])
