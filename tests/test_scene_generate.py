"""Scene / pose samplers against the M-pi-nets reference ranges; problem generation end to end."""
import importlib.util

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from socdiff_jax.robot import panda
from socdiff_jax.scene import generate as g
from socdiff_jax.scene import io

SEEDS = range(150)


def inside(lo, x, hi, eps=1e-12):
    return lo - eps <= x <= hi + eps


def points_in_obstacles(points, geom, margin=0.0):
    """Independent point-in-obstacle test (scipy rotations), (N, 3) -> (N,) bool."""
    hit = np.zeros(len(points), bool)
    for c, d, q in zip(geom.cuboid_centers, geom.cuboid_dims, geom.cuboid_quats):
        local = Rotation.from_quat(q, scalar_first=True).inv().apply(points - c)
        hit |= np.all(np.abs(local) < d / 2 - margin, axis=-1)
    for c, r, h, q in zip(geom.cylinder_centers, geom.cylinder_radii, geom.cylinder_heights, geom.cylinder_quats):
        local = Rotation.from_quat(q, scalar_first=True).inv().apply(points - c)
        hit |= (np.hypot(local[:, 0], local[:, 1]) < r - margin) & (np.abs(local[:, 2]) < h / 2 - margin)
    return hit


def box_points(rng, box, n, shrink=0.0):
    R = Rotation.from_quat(box.quat_wxyz, scalar_first=True)
    return box.center + R.apply(rng.uniform(-0.5, 0.5, (n, 3)) * (box.dims - 2 * shrink))


def yaw_of(q):
    return Rotation.from_quat(q, scalar_first=True).as_euler("xyz")[2]


# ----------------------------------------------------------------------------- tabletop


def test_tabletop_ranges():
    sides, heights_zero = 0, 0
    for s in SEEDS:
        geo = g.sample_tabletop(np.random.default_rng(s))
        p = geo.params
        h = p["table_height"]
        heights_zero += h == 0.0
        assert inside(0, h, 0.4)
        assert inside(0.275, p["front_x"][0], 0.375) and inside(1.275, p["front_x"][1], 1.375)
        assert inside(1.5, p["front_y"][1], 1.65)
        if p["has_side_table"]:
            sides += 1
            assert inside(-1.0, p["front_y"][0], -0.75)
            assert inside(-0.325, p["side_y"][1], -0.275) and p["side_y"][0] == p["front_y"][0]
            assert p["side_x"][1] == p["front_x"][0] and inside(0, p["side_x"][1] - p["side_x"][0], 1.375)
            assert inside(0.55, p["side_task_fraction"], 0.65)
        else:
            assert inside(-0.75, p["front_y"][0], -0.55)
        assert inside(0.55, p["front_task_fraction"], 0.65)
        # Tables (all cuboids but the objects) span z in [-0.02, h]; the mount table's top is z = 0.
        n_tables = 3 + 2 * p["has_side_table"]
        lo = geo.cuboid_centers[:n_tables, 2] - geo.cuboid_dims[:n_tables, 2] / 2
        hi = geo.cuboid_centers[:n_tables, 2] + geo.cuboid_dims[:n_tables, 2] / 2
        np.testing.assert_allclose(lo, -0.02, atol=1e-12)
        np.testing.assert_allclose(hi[:-1], h, atol=1e-12)
        np.testing.assert_allclose(hi[-1], 0.0, atol=1e-12)
        mount_hi_x = geo.cuboid_centers[n_tables - 1, 0] + geo.cuboid_dims[n_tables - 1, 0] / 2
        np.testing.assert_allclose(mount_hi_x, p["front_x"][0], atol=1e-12)  # meets the front table
        # Objects: 1..14, sizes in range, resting on the table, centres >= 0.05 apart.
        objs = p["objects"]
        assert 1 <= len(objs) <= p["num_objects_requested"] <= 14 and p["num_objects_requested"] >= 3
        assert len(objs) == geo.cuboid_centers.shape[0] - n_tables + geo.cylinder_centers.shape[0]
        for o in objs:
            height = o["height"] if o["kind"] == "cylinder" else o["dims"][2]
            assert inside(0.05, height, 0.35)
            np.testing.assert_allclose(o["center"][2] - height / 2, h, atol=1e-12)
            xy = [o["radius"]] if o["kind"] == "cylinder" else list(o["dims"][:2])
            assert all(inside(0.05, v, 0.15) for v in xy)
            if o["kind"] == "cuboid":
                assert inside(0, o["yaw"], np.pi / 2)
            on_task = any(inside(t["x"][0], o["center"][0], t["x"][1]) and inside(t["y"][0], o["center"][1], t["y"][1])
                          for t in p["task_tables"])
            assert on_task
        c = np.array([o["center"][:2] for o in objs])
        dist = np.linalg.norm(c[:, None] - c[None], axis=-1) + np.eye(len(c)) * 9
        assert dist.min() > 0.05
    # Probabilities: side table p 0.5, zero height p 0.35 (loose binomial bounds, n = 150).
    assert 45 <= sides <= 105 and 25 <= heights_zero <= 80


def test_tabletop_pose_rules():
    rng = np.random.default_rng(0)
    for s in range(20):
        geo = g.sample_tabletop(np.random.default_rng(s))
        T = g.sample_tabletop_poses(rng, geo, 64)
        roll, pitch, yaw = Rotation.from_matrix(T[:, :3, :3]).as_euler("xyz").T  # extrinsic = URDF rpy
        # roll in [3pi/4, 5pi/4] reads as |roll| >= 3pi/4 in (-pi, pi]; pitch/yaw may be folded by pi
        # when roll wraps, so compare the rotation with the rule via its rpy of the canonical branch.
        R_rule = Rotation.from_euler("xyz", np.stack([np.mod(roll, 2 * np.pi), pitch, yaw], -1))
        assert np.allclose(R_rule.as_matrix(), T[:, :3, :3], atol=1e-9)
        assert np.all(np.abs(roll) >= 3 * np.pi / 4 - 1e-9)
        assert np.all(np.abs(pitch) <= np.pi / 8 + 1e-9) and np.all(np.abs(yaw) <= np.pi / 2 + 1e-9)
        # Height above the support: table top or an object's top, plus 0.01 .. 0.12.
        h = geo.params["table_height"]
        tops = [h] + [o["center"][2] + (o["height"] if o["kind"] == "cylinder" else o["dims"][2]) / 2
                      for o in geo.params["objects"]]
        dz = T[:, 2, 3][:, None] - np.array(tops)[None]
        assert np.all(np.any((dz >= 0.01 - 1e-12) & (dz <= 0.12 + 1e-12), axis=1))


# ----------------------------------------------------------------------------- cubby


def test_cubby_ranges_and_free_pockets():
    rng = np.random.default_rng(0)
    for s in SEEDS:
        geo = g.sample_cubby(np.random.default_rng(s))
        p = geo.params
        assert inside(0.45, p["front"], 0.65) and inside(0.15, p["back"] - p["front"], 0.55)
        assert inside(0.6, p["left"], 0.8) and inside(-0.8, p["right"], -0.6)
        assert inside(0.1, p["bottom"], 0.3) and inside(0.6, p["top"], 0.8)
        assert inside(0.35, p["mid_z"], 0.55) and inside(-0.1, p["mid_y"], 0.1)
        assert inside(0.01, p["thickness"], 0.03) and inside(-np.pi / 18, p["yaw"], np.pi / 18)
        assert geo.cuboid_centers.shape == (7, 3) and len(geo.support_volumes) == 4
        np.testing.assert_allclose([yaw_of(q) for q in geo.cuboid_quats], p["yaw"], atol=1e-12)
        # The back wall reaches the floor.
        np.testing.assert_allclose(geo.cuboid_centers[0, 2] - geo.cuboid_dims[0, 2] / 2, 0.0, atol=1e-12)
        if s < 30:  # Monte Carlo: pockets (less half a board) hold no obstacle point
            for v in geo.support_volumes:
                pts = box_points(rng, v, 400, shrink=p["thickness"] / 2 + 1e-6)
                assert not points_in_obstacles(pts, geo).any()
            # ... and the four pockets cover the cubby's interior between the boards.
            vol = sum(np.prod(v.dims) for v in geo.support_volumes)
            np.testing.assert_allclose(vol, (p["back"] - p["front"]) * (p["left"] - p["right"]) * (p["top"] - p["bottom"]))


@pytest.mark.parametrize("a,b", [(0, 1), (0, 2), (0, 3), (1, 2)])
def test_merged_cubby_shares_one_pocket(a, b):
    rng = np.random.default_rng(a * 4 + b)
    for s in range(20):
        params = g.sample_cubby_params(np.random.default_rng(s))
        shelf, wall = g.merge_flags(a, b)
        merged = g.cubby_geometry(params, remove_shelf=shelf, remove_wall=wall)
        orig = g.cubby_geometry(params)
        assert merged.cuboid_centers.shape[0] == 7 - shelf - wall and np.all(merged.cuboid_dims > 0)
        k = g.merged_pocket_index(a, shelf, wall)
        assert k == g.merged_pocket_index(b, shelf, wall)
        big = merged.support_volumes[k]
        for i in (a, b):
            pts = box_points(rng, orig.support_volumes[i], 200)
            assert g.points_in_box(pts, big, tol=1e-9).all()
        # The merged pocket is obstacle-free and other merged pockets are disjoint from it.
        pts = box_points(rng, big, 500, shrink=params["thickness"] / 2 + 1e-6)
        assert not points_in_obstacles(pts, merged).any()
        for j, v in enumerate(merged.support_volumes):
            if j != k:
                assert not g.points_in_box(pts, v).any()


def test_pocket_pose_rule():
    rng = np.random.default_rng(1)
    geo = g.sample_cubby(rng)
    for v in geo.support_volumes:
        T = g.sample_pocket_poses(rng, v, 256)
        np.testing.assert_allclose(T[:, :3, 0], np.broadcast_to([0, 0, -1], (256, 3)), atol=1e-12)
        z = T[:, :3, 2]
        assert np.allclose(z[:, 2], 0) and np.all(np.abs(np.arctan2(z[:, 1], z[:, 0])) <= np.pi / 4 + 1e-12)
        assert np.allclose(np.linalg.det(T[:, :3, :3]), 1.0)
        assert g.points_in_box(T[:, :3, 3], v).all()


# ----------------------------------------------------------------------------- dresser


def test_dresser_ranges_and_drawers():
    rng = np.random.default_rng(0)
    for s in SEEDS:
        geo = g.sample_dresser(np.random.default_rng(s))
        p = geo.params
        assert inside(0.8, p["width"], 1.2) and inside(0.2, p["depth"], 0.4) and inside(0.55, p["height"], 0.85)
        assert inside(0.55, p["x"], 0.75) and inside(-0.1, p["y"], 0.1)
        assert inside(np.pi / 2 - np.pi / 3, p["yaw"], np.pi / 2 + np.pi / 3)
        n = p["num_drawers"]
        assert 2 <= n <= 5 and len(p["open_drawers"]) == 2
        assert geo.cuboid_centers.shape[0] == 6 * n + 4 < 40 and len(geo.support_volumes) == n
        # On the floor: lowest corner at z = 0 (boxes are yawed only, so z extents are exact).
        zmin = (geo.cuboid_centers[:, 2] - geo.cuboid_dims[:, 2] / 2).min()
        np.testing.assert_allclose(zmin, 0.0, atol=1e-12)
        thick = np.sort(geo.cuboid_dims, axis=1)[:, 0]
        assert set(np.round(thick, 4)) <= {0.01, 0.019, 0.004}
        # Compartments tile the front face exactly (areas + dividers = width x height).
        area = sum(w * h for _, _, w, h in p["drawers"])
        div = sum(sw * sh for _, (sw, sh) in p["dividers"])
        overlap = 0.0  # divider crossings: a child divider abuts its parent, never crosses it
        np.testing.assert_allclose(area + div - overlap, p["width"] * p["height"], rtol=1e-9)
        front = np.array([np.cos(p["yaw"] + np.pi / 2), np.sin(p["yaw"] + np.pi / 2), 0.0])  # body +y
        for k, v in enumerate(geo.support_volumes):
            pts = box_points(rng, v, 200)
            assert not points_in_obstacles(pts, geo).any()
            u0, v0, w, h = p["drawers"][k]
            assert inside(0, v.dims[2], h - 0.075 + 1e-9)
            # Open drawers are pulled out by 0.9 x drawer depth (0.81 x dresser depth) along the front.
            closed = g.dresser_geometry(p, ()).support_volumes[k]
            shift = (v.center - closed.center) @ front
            expect = 0.81 * p["depth"] if k in p["open_drawers"] else 0.0
            np.testing.assert_allclose(shift, expect, atol=1e-9)
        assert front[0] < -0.4  # the front faces the robot within 60 degrees


def test_drawer_pose_rule_and_same_height_rejection():
    rng = np.random.default_rng(2)
    geo = g.sample_dresser(rng)
    T = g.sample_drawer_poses(rng, geo.support_volumes[0], 256)
    np.testing.assert_allclose(T[:, :3, 2], np.broadcast_to([0, 0, -1], (256, 3)), atol=1e-12)
    x = T[:, :3, 0]
    assert np.allclose(x[:, 2], 0) and np.all(np.abs(np.arctan2(x[:, 1], x[:, 0])) <= np.pi / 4 + 1e-12)
    # A two-drawer dresser split side by side: both drawers at one height, pair kept 30% of the time.
    layout = dict(width=1.0, depth=0.3, height=0.7, x=0.65, y=0.0, yaw=np.pi / 2,
                  drawers=[(-0.5, 0.0, 0.495, 0.7), (0.005, 0.0, 0.495, 0.7)], dividers=[((0.0, 0.35), (0.01, 0.7))])
    two = g.dresser_geometry(layout, ())
    kept = np.mean([g._drawer_pairs(np.random.default_rng(s), two) is not None for s in range(2000)])
    assert 0.26 < kept < 0.34


# ----------------------------------------------------------------------------- problems


def fake_valid(scene, qs):
    """Placeholder validator (within limits only): geometry tests that need no mesh check."""
    return np.all((qs >= panda.JOINT_LIMITS[:, 0]) & (qs <= panda.JOINT_LIMITS[:, 1]), axis=-1)


@pytest.fixture(scope="module")
def numpy_ik():
    return g.numpy_ik_fn()


def test_generate_deterministic_and_index_independent(numpy_ik):
    a = g.generate_problems("cubby", "task_oriented", 2, 7, ik_fn=numpy_ik, config_valid=fake_valid)
    b = g.generate_problems("cubby", "task_oriented", 2, 7, ik_fn=numpy_ik, config_valid=fake_valid)
    c = g.generate_problems("cubby", "task_oriented", 1, 7, start_index=1, ik_fn=numpy_ik, config_valid=fake_valid)
    d = g.generate_problems("cubby", "task_oriented", 1, 8, ik_fn=numpy_ik, config_valid=fake_valid)
    for x, y in ((a[0], b[0]), (a[1], b[1]), (a[1], c[0])):
        assert io.spec_to_dict(x) == io.spec_to_dict(y)
    assert io.spec_to_dict(a[0]) != io.spec_to_dict(d[0])


checker_available = importlib.util.find_spec("socdiff_jax.check") is not None


@pytest.mark.skipif(not checker_available, reason="socdiff_jax.check (MeshChecker) not written yet")
@pytest.mark.parametrize(
    "scene_type,problem_type",
    [("tabletop", "task_oriented"), ("cubby", "neutral_start"), ("merged_cubby", "task_oriented"), ("dresser", "neutral_goal")],
)
def test_generated_problem_valid_under_mesh_check(numpy_ik, scene_type, problem_type):
    """Start/goal collision-free under a fresh MeshChecker of the saved problem; goal = FK; volumes right."""
    import jax.numpy as jnp

    from socdiff_jax.check import MeshChecker
    from socdiff_jax.robot.kinematics import frame_pose, load_robot

    spec = g.generate_problem(scene_type, problem_type, np.random.default_rng(11), ik_fn=numpy_ik)
    spec = io.spec_from_dict(io.spec_to_dict(spec))  # what a file would give
    checker = MeshChecker(io.scene_from_spec(spec))
    assert checker.configs_valid(np.stack([spec.start, spec.goal_q])).all()
    T = np.asarray(frame_pose(load_robot(), jnp.asarray(spec.goal_q), "right_gripper"), np.float64)
    np.testing.assert_allclose(spec.goal_position, T[:3, 3], atol=1e-5)
    assert g.points_in_box(spec.goal_position[None], spec.target_volume)[0]
    for v in spec.negative_volumes:
        assert not g.points_in_box(spec.goal_position[None], v)[0]
    if problem_type == "neutral_start":
        assert np.all(spec.start - panda.NEUTRAL >= 0) and np.all(spec.start - panda.NEUTRAL <= 0.25)
    if problem_type == "neutral_goal":
        assert np.all(spec.goal_q - panda.NEUTRAL >= 0) and np.all(spec.goal_q - panda.NEUTRAL <= 0.25)
        np.testing.assert_allclose(spec.target_volume.dims, 0.05)
    if scene_type in ("cubby", "merged_cubby", "dresser") and problem_type != "neutral_goal":
        n_vol = {"cubby": 4, "dresser": None}.get(scene_type)
        if n_vol:
            assert len(spec.negative_volumes) == n_vol - 1
        if problem_type == "task_oriented":  # the start lies in the target pocket only for merged cubbies
            start_pos, _ = io.right_gripper_pose(spec.start)
            assert g.points_in_box(start_pos[None], spec.target_volume)[0] == (scene_type == "merged_cubby")
    p = io.to_problem(spec)
    assert int(np.asarray(p.scene.cuboid_mask).sum()) == spec.num_cuboids


def test_gripper_prefilter_is_conservative():
    """Poses the vertex prefilter rejects are in mesh collision for every arm configuration
    reaching them: checked on IK solutions with MeshChecker (env contact)."""
    pytest.importorskip("socdiff_jax.check")
    from socdiff_jax.check import MeshChecker

    rng = np.random.default_rng(3)
    geo = g.sample_cubby(rng)
    T = np.concatenate([g.sample_pocket_poses(rng, v, 16) for v in geo.support_volumes])
    T[::2, :3, 3] += rng.uniform(-0.08, 0.08, (len(T[::2]), 3))  # push half of them into the boards
    hit = g.gripper_collides(T, geo)
    q, ok = g.numpy_ik_fn(num_seeds=8)(T, rng)
    spec = io.ProblemSpec("cubby", "task_oriented", panda.NEUTRAL.copy(), np.zeros(3), np.array([1.0, 0, 0, 0]), None,
                          io.default_target_volume(np.zeros(3)), (), geo.cuboid_centers, geo.cuboid_dims, geo.cuboid_quats)
    report = MeshChecker(io.scene_from_spec(spec)).config_report(q[ok])
    pose_of = np.repeat(np.arange(len(T)), 8).reshape(len(T), 8)[ok]
    assert hit.any() and (~hit).any()
    assert not report["env_free"][hit[pose_of]].any()


@pytest.mark.skipif(not checker_available, reason="socdiff_jax.check (MeshChecker) not written yet")
def test_cli_generate_same_seed_same_file_and_show_and_render(tmp_path, monkeypatch, numpy_ik, capsys):
    from socdiff_jax import cli

    monkeypatch.setattr(g, "default_ik_fn", lambda: numpy_ik)  # skip the JAX IK compile in tests
    args = ["problems", "generate", "--scene", "merged_cubby", "--type", "neutral_goal", "--n", "2", "--seed", "5",
            "--no-progress", "--out"]
    assert cli.main(args + [str(tmp_path / "a.jsonl")]) == 0
    assert cli.main(args + [str(tmp_path / "b.jsonl")]) == 0
    assert (tmp_path / "a.jsonl").read_bytes() == (tmp_path / "b.jsonl").read_bytes()
    assert cli.main(args[:-1] + ["--seed", "6", "--out", str(tmp_path / "c.jsonl")]) == 0
    assert (tmp_path / "a.jsonl").read_bytes() != (tmp_path / "c.jsonl").read_bytes()
    capsys.readouterr()
    assert cli.main(["problems", "show", str(tmp_path / "a.jsonl")]) == 0
    out = capsys.readouterr().out
    assert "2 problem(s)" in out and "merged_cubby" in out and "neutral_goal" in out
    # Render one problem with a straight-line trajectory overlaid.
    spec = io.load_problem_set(tmp_path / "a.jsonl")[0]
    io.save_problem(spec, tmp_path / "p.json")
    io.save_trajectory(tmp_path / "t.json", np.linspace(spec.start, spec.goal_q, 8))
    png = tmp_path / "scene.png"
    assert cli.main(["render", str(tmp_path / "p.json"), "--out", str(png), "--trajectory", str(tmp_path / "t.json")]) == 0
    data = png.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
    # Bad input: exit code 3 with the field named.
    (tmp_path / "bad.json").write_text('{"format": "socdiff.problem/1"}')
    assert cli.main(["render", str(tmp_path / "bad.json"), "--out", str(png)]) == cli.EXIT_BAD_INPUT
    assert "'scene_type'" in capsys.readouterr().err
