"""Batch path (many problems per scene): invariants under an independent mesh check, determinism."""
import importlib.util

import numpy as np
import pytest

from socdiff_jax.robot import panda
from socdiff_jax.scene import generate as g
from socdiff_jax.scene import io

checker_available = importlib.util.find_spec("socdiff_jax.check") is not None
needs_checker = pytest.mark.skipif(not checker_available, reason="socdiff_jax.check (MeshChecker) not written yet")
MAX_POSES = 16


@pytest.fixture(scope="module")
def numpy_ik():
    return g.numpy_ik_fn()


def fake_valid(scene, qs):
    """Placeholder validator (within limits only) for tests that need no mesh check."""
    return np.all((qs >= panda.JOINT_LIMITS[:, 0]) & (qs <= panda.JOINT_LIMITS[:, 1]), axis=-1)


class Counting:
    """Wraps ik_fn (T, rng) or config_valid (scene, qs) and records its batch argument's shape."""

    def __init__(self, f, arg):
        self.f, self.arg, self.shapes = f, arg, []

    def __call__(self, *args):
        self.shapes.append(np.shape(args[self.arg]))
        return self.f(*args)


def _first_scene(scene_type, numpy_ik, n, seed0=0, **kw):
    """The first seed whose scene gives n problems (the generator may return fewer)."""
    for seed in range(seed0, seed0 + 12):
        specs = g.generate_scene_problems(scene_type, np.random.default_rng(seed), n, ik_fn=numpy_ik,
                                          max_poses=MAX_POSES, **kw)
        if len(specs) >= min(n, 3):
            return seed, specs
    raise AssertionError(f"no {scene_type} scene with problems in 12 seeds")


@needs_checker
@pytest.mark.parametrize("scene_type", ["tabletop", "cubby", "merged_cubby", "dresser"])
def test_batch_problems_valid_under_mesh_check(numpy_ik, scene_type):
    """Every problem: start/goal collision-free under a fresh MeshChecker of the saved file,
    goal pose = JAX FK of goal_q, goal inside the target and outside every negative volume,
    task_oriented pairs in different pockets / drawers (one merged pocket for merged cubbies)."""
    import jax.numpy as jnp

    from socdiff_jax.check import MeshChecker
    from socdiff_jax.robot.kinematics import frame_pose, load_robot

    _, specs = _first_scene(scene_type, numpy_ik, 8)
    robot = load_robot()
    specs = [io.spec_from_dict(io.spec_to_dict(s)) for s in specs]  # what a file would give
    checker = MeshChecker(io.scene_from_spec(specs[0]))  # one scene: same obstacles in every problem
    for s in specs:
        np.testing.assert_array_equal(s.cuboid_centers, specs[0].cuboid_centers)
        assert checker.configs_valid(np.stack([s.start, s.goal_q])).all()
        T = np.asarray(frame_pose(robot, jnp.asarray(s.goal_q), "right_gripper"), np.float64)
        np.testing.assert_allclose(s.goal_position, T[:3, 3], atol=1e-5)
        R = g.transforms.quat_to_rotmat(np.asarray(s.goal_quat_wxyz))
        np.testing.assert_allclose(R, T[:3, :3], atol=1e-5)
        assert g.points_in_box(s.goal_position[None], s.target_volume)[0]
        for v in s.negative_volumes:
            assert not g.points_in_box(s.goal_position[None], v)[0]
        start_pos, _ = io.right_gripper_pose(s.start)
        if s.problem_type == "neutral_start":
            assert np.all(s.start - panda.NEUTRAL >= 0) and np.all(s.start - panda.NEUTRAL <= 0.25)
        if s.problem_type == "neutral_goal":
            assert np.all(s.goal_q - panda.NEUTRAL >= 0) and np.all(s.goal_q - panda.NEUTRAL <= 0.25)
            np.testing.assert_allclose(s.target_volume.dims, 0.05)
        if scene_type == "tabletop":
            np.testing.assert_allclose(s.target_volume.dims, 0.05)
            np.testing.assert_allclose(s.target_volume.center, s.goal_position)
            assert s.negative_volumes == ()
        if scene_type == "cubby" and s.problem_type != "neutral_goal":
            assert len(s.negative_volumes) == 3
        if s.problem_type == "task_oriented" and scene_type != "tabletop":
            assert s.extra["start_volume"] != s.extra["goal_volume"]
            # The start lies in the target pocket only for merged cubbies (shared pocket).
            assert g.points_in_box(start_pos[None], s.target_volume)[0] == (scene_type == "merged_cubby")
        if s.problem_type == "task_oriented":
            assert not np.allclose(s.start, s.goal_q)
    # No two problems are the same (start, goal) pair.
    keys = {(s.problem_type, tuple(np.round(s.start, 9)), tuple(np.round(s.goal_q, 9))) for s in specs}
    assert len(keys) == len(specs)


def test_batch_deterministic_one_ik_and_check_call_per_round(numpy_ik):
    """Same rng seed -> same problems; each round is one fixed-shape IK call and one check call."""
    ik, val = Counting(numpy_ik, 0), Counting(fake_valid, 1)
    a = g.generate_scene_problems("cubby", np.random.default_rng(4), 10, ik_fn=ik, config_valid=val, max_poses=MAX_POSES)
    b = g.generate_scene_problems("cubby", np.random.default_rng(4), 10, ik_fn=numpy_ik, config_valid=fake_valid,
                                  max_poses=MAX_POSES)
    c = g.generate_scene_problems("cubby", np.random.default_rng(5), 10, ik_fn=numpy_ik, config_valid=fake_valid,
                                  max_poses=MAX_POSES)
    assert len(a) == 10 and [io.spec_to_dict(x) for x in a] == [io.spec_to_dict(x) for x in b]
    assert io.spec_to_dict(a[0]) != io.spec_to_dict(c[0])
    assert 1 <= len(ik.shapes) == len(val.shapes)
    assert all(s == (MAX_POSES, 4, 4) for s in ik.shapes)
    assert {x.problem_type for x in a} <= set(g.PROBLEM_TYPES)


def test_batch_type_selection_and_cubby_pockets(numpy_ik):
    """Only the requested types appear; cubby task pairs use all four pockets, never one twice."""
    specs = g.generate_scene_problems("cubby", np.random.default_rng(2), 12, problem_types=("task_oriented",),
                                      ik_fn=numpy_ik, config_valid=fake_valid, max_poses=MAX_POSES)
    assert specs and all(s.problem_type == "task_oriented" for s in specs)
    pairs = {(s.extra["start_volume"], s.extra["goal_volume"]) for s in specs}
    assert all(a != b and 0 <= a < 4 and 0 <= b < 4 for a, b in pairs)
    assert len({v for p in pairs for v in p}) >= 3
    for s in specs:  # target = the goal's pocket, negatives = the other three
        assert len(s.negative_volumes) == 3
        assert not any(v.center.tolist() == s.target_volume.center.tolist() for v in s.negative_volumes)
    with pytest.raises(ValueError):
        g.generate_scene_problems("cubby", np.random.default_rng(0), 2, problem_types=("nope",))


def test_batch_weights_respected(numpy_ik):
    """type_weights (0, 1, 0) gives neutral_start only."""
    specs = g.generate_scene_problems("cubby", np.random.default_rng(3), 6, type_weights=(0, 1, 0), ik_fn=numpy_ik,
                                      config_valid=fake_valid, max_poses=MAX_POSES)
    assert specs and all(s.problem_type == "neutral_start" for s in specs)


def test_per_scene_shards_match_whole_run(numpy_ik):
    """generate_problems_per_scene: exactly n problems, per_scene share a scene, and a shard
    (start_index) equals the same slice of the whole run."""
    kw = {"ik_fn": numpy_ik, "config_valid": fake_valid, "max_poses": MAX_POSES, "problem_types": ("neutral_start",)}
    whole = g.generate_problems_per_scene("cubby", 7, 9, 3, **kw)
    part = g.generate_problems_per_scene("cubby", 3, 9, 3, start_index=4, **kw)
    assert len(whole) == 7 and len(part) == 3
    assert [io.spec_to_dict(x) for x in whole[4:7]] == [io.spec_to_dict(x) for x in part]
    scenes = [tuple(np.round(s.cuboid_centers.ravel(), 9)) for s in whole]
    assert scenes[0] == scenes[1] == scenes[2] and scenes[3] == scenes[4] == scenes[5] and scenes[0] != scenes[3]


@needs_checker
def test_cli_per_scene(tmp_path, monkeypatch, numpy_ik):
    from socdiff_jax import cli

    monkeypatch.setattr(g, "default_batch_ik_fn", lambda: numpy_ik)  # skip the JAX IK compile in tests
    monkeypatch.setattr(g, "SCENE_MAX_POSES", MAX_POSES)
    args = ["problems", "generate", "--scene", "cubby", "--type", "neutral_goal", "--n", "4", "--seed", "5",
            "--per-scene", "2", "--no-progress", "--out"]
    assert cli.main(args + [str(tmp_path / "a.jsonl")]) == 0
    assert cli.main(args + [str(tmp_path / "b.jsonl")]) == 0
    assert (tmp_path / "a.jsonl").read_bytes() == (tmp_path / "b.jsonl").read_bytes()
    specs = io.load_problem_set(tmp_path / "a.jsonl")
    assert len(specs) == 4 and all(s.problem_type == "neutral_goal" for s in specs)
    np.testing.assert_array_equal(specs[0].cuboid_centers, specs[1].cuboid_centers)
    assert cli.main(args[:-3] + ["0", "--no-progress", "--out", str(tmp_path / "c.jsonl")]) == cli.EXIT_BAD_INPUT


def test_gripper_collides_matches_scipy_brute_force():
    """The (vectorised) gripper-vertex filter against a per-box scipy-rotation loop, on a
    dresser (yawed boxes) and a tabletop (cylinders), poses jittered into the obstacles."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(6)
    P = g.gripper_points()
    for geo in (g.sample_dresser(rng), g.sample_tabletop(rng)):
        T = (np.concatenate([g.sample_drawer_poses(rng, v, 24) for v in geo.support_volumes])
             if geo.scene_type == "dresser" else g.sample_tabletop_poses(rng, geo, 64))
        T[::2, :3, 3] += rng.uniform(-0.06, 0.06, (len(T[::2]), 3))
        expect = np.zeros(len(T), bool)
        for n in range(len(T)):
            w = P @ T[n, :3, :3].T + T[n, :3, 3]
            for c, d, q in zip(geo.cuboid_centers, geo.cuboid_dims, geo.cuboid_quats):
                loc = Rotation.from_quat(q, scalar_first=True).inv().apply(w - c)
                expect[n] |= np.any(np.all(np.abs(loc) < d / 2 - 1e-4, axis=-1))
            for c, r, h, q in zip(geo.cylinder_centers, geo.cylinder_radii, geo.cylinder_heights, geo.cylinder_quats):
                loc = Rotation.from_quat(q, scalar_first=True).inv().apply(w - c)
                expect[n] |= np.any((np.hypot(loc[:, 0], loc[:, 1]) < r - 1e-4) & (np.abs(loc[:, 2]) < h / 2 - 1e-4))
        assert expect.any() and (~expect).any()
        np.testing.assert_array_equal(g.gripper_collides(T, geo), expect)
