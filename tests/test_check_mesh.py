"""MeshChecker (MuJoCo CPU) against geometric constructions and pybullet closest points."""
import pytest
import numpy as np
import pybullet as pb

from socdiff_jax.check import MeshChecker, interpolate, within_limits
from socdiff_jax.check.random_scenes import make_scene, random_configs, random_scene
from socdiff_jax.robot import panda

IDQ = np.array([1.0, 0, 0, 0])


def _hand_position(q, frame="panda_hand"):
    """World position of a frame by the JAX forward kinematics (independent of MuJoCo)."""
    from socdiff_jax.robot import kinematics

    return np.asarray(kinematics.frame_pose(kinematics.load_robot(), np.asarray(q, np.float32), frame))[:3, 3]


def _sweep_and_post():
    """Joint 1 swept from -1 to +1 rad (the gripper passes through the x-z plane at q1 = 0) and a checker of a thin
    post standing where the gripper is at the mid configuration only -> (q0, q1, qm, checker)."""
    q0 = panda.NEUTRAL.copy()
    q0[0] = -1.0
    q1 = q0.copy()
    q1[0] = 1.0
    qm = 0.5 * (q0 + q1)
    p = _hand_position(qm)  # independent reference: JAX FK, not MuJoCo
    return q0, q1, qm, MeshChecker(make_scene(cuboids=[(p, np.array([0.03, 0.03, 0.03]), IDQ)]))


def test_waypoints_free_but_segment_collides():
    q0, q1, qm, checker = _sweep_and_post()
    r = checker.config_report(np.stack([q0, q1, qm]))
    assert r["env_free"][0] and r["env_free"][1] and not r["env_free"][2]
    rep = checker.check_trajectory(np.stack([q0, q1]))
    assert not rep.collision_free and rep.self_collision_free and rep.within_joint_limits
    assert rep.first_collision_waypoint == 0 and 0.2 < rep.first_collision_position < 0.5
    assert rep.first_collision_kind == "env" and "cuboid0" in rep.first_collision_pair
    # Checking only the two waypoints (coarser than the segment) misses it.
    assert checker.check_trajectory(np.stack([q0, q1]), resolution_rad=10.0).collision_free


def test_waypoint_verdicts_match_config_report():
    # The waypoint-only verdicts come from check_trajectory's one pass; the reference is config_report
    # on the waypoints alone. A segment collision leaves them true; a waypoint collision makes them false.
    q0, q1, qm, checker = _sweep_and_post()
    rng = np.random.default_rng(0)
    cases = [np.stack([q0, q1]), np.stack([q0, qm, q1]), np.stack([q0, np.zeros(7), q1])]
    cases += [random_configs(rng, 4) for _ in range(3)]
    seen = set()
    for w in cases:
        rep = checker.check_trajectory(w)
        ref = checker.config_report(w)
        assert rep.waypoints_collision_free == bool(ref["env_free"].all())
        assert rep.waypoints_self_collision_free == bool(ref["self_free"].all())
        assert rep.collision_free <= rep.waypoints_collision_free  # along the segments implies at the waypoints
        seen.add((rep.collision_free, rep.waypoints_collision_free, rep.waypoints_self_collision_free))
    assert {(False, True, True), (False, False, True)} <= seen and any(not s for _, _, s in seen)
    # A pass that stops at the first collision before the end does not know the waypoint verdicts.
    rep = checker.check_trajectory(np.stack([q0, qm, q1]), stop_at_first=True)
    assert not rep.valid and rep.waypoints_collision_free is None and rep.waypoints_self_collision_free is None
    rep = MeshChecker(None).check_trajectory(np.stack([panda.NEUTRAL, panda.NEUTRAL]), stop_at_first=True)
    assert rep.valid and rep.waypoints_collision_free and rep.waypoints_self_collision_free


def test_self_collision_folded_and_neutral():
    checker = MeshChecker(None)
    r = checker.config_report(np.stack([panda.NEUTRAL, np.zeros(7)]))
    assert r["self_free"][0] and not r["self_free"][1]  # q = 0: wrist folds link7 into link5
    assert set(r["self_pair"][1]) & {"panda_link5"}
    assert r["env_free"].all()


def test_joint_limits():
    q = panda.NEUTRAL.copy()
    q[3] = 0.0  # joint 4 upper limit is -0.0698
    assert not within_limits(q[None])[0]
    q2 = panda.NEUTRAL.copy()
    q2[6] = panda.JOINT_LIMITS[6, 1] + 0.5 * panda.JOINT_LIMIT_TOLERANCE
    assert within_limits(q2[None])[0]
    assert not MeshChecker(None).configs_valid(q[None])[0]
    rep = MeshChecker(None).check_trajectory(np.stack([panda.NEUTRAL, q]))
    assert not rep.within_joint_limits


def test_interpolate_resolution():
    w = np.stack([np.zeros(7), np.full(7, 0.26), np.full(7, 0.26)])
    qs, pos = interpolate(w, 0.05)
    assert np.max(np.abs(np.diff(qs, axis=0))) <= 0.05 + 1e-12
    np.testing.assert_allclose(qs[0], w[0])
    np.testing.assert_allclose(qs[-1], w[-1])
    assert pos[-1] == 2 and np.all(np.diff(pos) > 0)


def _pybullet_env_free(scene, qs):
    """Reference: pybullet closest points (< 0 = penetration), robot links 1.. vs obstacles."""
    return ~(_pybullet_clearance(scene, qs, 0.0) < 0)


def _pybullet_clearance(scene, qs, cap):
    """Reference: pybullet's closest distance within `cap` (inf beyond it), robot links 1.. vs obstacles."""
    cid = pb.connect(pb.DIRECT)
    try:
        robot = pb.loadURDF(str(panda.urdf_path()), useFixedBase=True, physicsClientId=cid)
        bodies = []
        for c, d, q in zip(scene.cuboid_center[scene.cuboid_mask], scene.cuboid_dims[scene.cuboid_mask],
                           scene.cuboid_quat[scene.cuboid_mask]):
            s = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=d / 2, physicsClientId=cid)
            bodies.append(pb.createMultiBody(0, s, basePosition=c, baseOrientation=[q[1], q[2], q[3], q[0]],
                                             physicsClientId=cid))
        out = []
        joints = [0, 1, 2, 3, 4, 5, 6]
        for q in qs:
            for j, v in zip(joints, q):
                pb.resetJointState(robot, j, v, physicsClientId=cid)
            for j in (9, 10):
                pb.resetJointState(robot, j, panda.FINGER_OPENING, physicsClientId=cid)
            dmin = np.inf
            for b in bodies:
                for pt in pb.getClosestPoints(robot, b, cap, physicsClientId=cid):
                    if pt[3] >= 0:  # link index; -1 = link0 (base), ignored
                        dmin = min(dmin, pt[8])
            out.append(dmin)
        return np.array(out)
    finally:
        pb.disconnect(cid)


def test_env_agrees_with_pybullet():
    rng = np.random.default_rng(3)
    scene = random_scene(rng, num_cuboids=8, num_cylinders=0)
    qs = random_configs(rng, 60)
    mine = MeshChecker(scene).config_report(qs)["env_free"]
    ref = _pybullet_env_free(scene, qs)
    assert 0 < mine.sum() < len(qs)  # the fixture exercises both outcomes
    assert np.mean(mine == ref) >= 0.95, (mine, ref)


def test_masked_out_and_link0_ignored():
    # A box through link0 only (floor slab) and a masked-out box through the arm: both ignored.
    scene = make_scene(cuboids=[(np.array([0, 0, 0.02]), np.array([0.4, 0.4, 0.04]), IDQ),
                                (np.array([0.3, 0, 0.6]), np.array([0.5, 0.5, 0.5]), IDQ)])
    scene = scene.replace(cuboid_mask=scene.cuboid_mask.copy())
    scene.cuboid_mask[1] = False
    assert MeshChecker(scene).config_report(panda.NEUTRAL[None])["env_free"][0]
    scene.cuboid_mask[1] = True
    assert not MeshChecker(scene).config_report(panda.NEUTRAL[None])["env_free"][0]


def test_cylinder_size_is_radius_and_half_height():
    # Cylinder centred below the gripper; its top reaches the gripper only with full height 2 * gap + margin.
    p = _hand_position(panda.NEUTRAL, "panda_grasptarget")  # fingertips: the gripper's lowest point
    base = p - np.array([0, 0, 0.30])
    short = make_scene(cylinders=[(base, 0.03, 0.30, IDQ)])  # top at p.z - 0.15: free
    tall = make_scene(cylinders=[(base, 0.03, 0.70, IDQ)])  # top at p.z + 0.05: collides
    assert MeshChecker(short).config_report(panda.NEUTRAL[None])["env_free"][0]
    assert not MeshChecker(tall).config_report(panda.NEUTRAL[None])["env_free"][0]


def test_config_valid_is_configs_valid_one_at_a_time():
    """The experts' single-configuration query gives configs_valid's answer on free, colliding,
    self-colliding, out-of-limit and NaN configurations."""
    rng = np.random.default_rng(11)
    scene = random_scene(rng, num_cuboids=12, num_cylinders=4)
    mesh = MeshChecker(scene)
    qs = random_configs(rng, 400)
    qs[:40] += rng.uniform(-0.5, 0.5, (40, 7))  # some leave the joint box
    qs[40] = np.nan
    qs[41] = panda.JOINT_LIMITS[:, 1] + panda.JOINT_LIMIT_TOLERANCE / 2  # inside the tolerance
    want = mesh.configs_valid(qs)
    rep = mesh.config_report(qs)
    assert want.sum() > 50 and (~rep["env_free"]).sum() > 50 and (~rep["within_limits"]).sum() > 10
    assert [mesh.config_valid(q) for q in qs] == want.tolist()
    with pytest.raises(ValueError, match="shape"):
        mesh.config_valid(qs[:2])


def test_env_clearance_moves_with_a_wall_and_agrees_with_pybullet():
    """A wide wall in front of the gripper: moving it away by 1 cm adds 1 cm of clearance (the closest point
    stays on its big face); through the gripper it is negative and the config invalid; beyond the cap it is the
    cap with no pair. Then random scenes against pybullet's closest points."""
    p = _hand_position(panda.NEUTRAL, "panda_grasptarget")
    wall = lambda x: make_scene(cuboids=[(np.array([x, 0.0, p[2]]), np.array([0.02, 1.0, 1.0]), IDQ)])
    d0, pair = MeshChecker(wall(p[0] + 0.15)).env_clearance(panda.NEUTRAL, cap=0.2)
    d1, _ = MeshChecker(wall(p[0] + 0.16)).env_clearance(panda.NEUTRAL, cap=0.2)
    assert 0.05 < d0 < 0.15 and "cuboid0" in pair and pair[0].startswith("panda_")
    assert abs((d1 - d0) - 0.01) < 2e-4, (d0, d1)
    inside = MeshChecker(wall(p[0]))
    dneg, _ = inside.env_clearance(panda.NEUTRAL)
    assert dneg < 0 and not inside.config_valid(panda.NEUTRAL)
    assert MeshChecker(wall(p[0] + 0.5)).env_clearance(panda.NEUTRAL, cap=0.05) == (0.05, None)
    assert MeshChecker(None).env_clearance(panda.NEUTRAL) == (0.05, None)
    with pytest.raises(ValueError, match="shape"):
        inside.env_clearance(np.zeros(6))
    with pytest.raises(ValueError, match="cap"):
        inside.env_clearance(panda.NEUTRAL, cap=0.0)
    rng = np.random.default_rng(5)
    scene = random_scene(rng, num_cuboids=8, num_cylinders=0)
    qs = random_configs(rng, 40)
    cap = 0.05
    mine = np.array([MeshChecker(scene).env_clearance(q, cap)[0] for q in qs])
    ref = np.minimum(_pybullet_clearance(scene, qs, cap), cap)
    near = (mine < cap) | (ref < cap)
    assert near.sum() >= 10  # the fixture has configurations near the boxes
    assert np.all(np.abs(mine - ref)[near] < 0.002), np.c_[mine, ref][near]  # within 1 mm here (35 near)


@pytest.mark.parametrize("stride", [1, 3, 8])
def test_trajectory_valid_is_check_trajectorys_verdict(stride):
    """The planner's final check reads trajectory_valid: the same configurations in another order, so the same
    verdict as check_trajectory(...).valid on free, colliding, self-colliding and out-of-limit paths."""
    rng = np.random.default_rng(7)
    q0, q1, _, post = _sweep_and_post()
    assert not post.trajectory_valid(np.stack([q0, q1]), stride=stride)  # only the segment's middle collides
    assert post.trajectory_valid(np.stack([q0, q1]), resolution_rad=10.0, stride=stride)  # too coarse to see it
    verdicts = []
    for s in range(3):
        checker = MeshChecker(random_scene(np.random.default_rng(s)))
        for _ in range(25):
            a, b = random_configs(rng, 2)
            w = np.linspace(a, b, int(rng.integers(2, 12)))
            if rng.random() < 0.2:  # a waypoint pushed past a joint limit
                w[int(rng.integers(len(w))), int(rng.integers(7))] += 4.0
            want = checker.check_trajectory(w, resolution_rad=0.1).valid
            assert checker.trajectory_valid(w, resolution_rad=0.1, stride=stride) == want
            verdicts.append(want)
    assert 0 < sum(verdicts) < len(verdicts)  # both answers were exercised
    w = np.stack([panda.NEUTRAL, panda.NEUTRAL])
    w[1, 0] = np.nan
    assert not MeshChecker(None).trajectory_valid(w)  # fails the limits first (check_trajectory cannot densify it)


def test_scene_models_from_the_cached_robot_spec_are_fresh_builds():
    # build_spec copies one parsed robot spec: each scene's model must equal one built from a fresh parse, and
    # no scene's obstacles may leak into the next
    import mujoco

    from socdiff_jax.check import mujoco_model
    from socdiff_jax.check.random_scenes import random_scene

    rng = np.random.default_rng(3)
    robot_geoms = mujoco_model.build_model(None).ngeom
    for n_cub, n_cyl in ((6, 3), (2, 0), (0, 1)):
        scene = random_scene(rng, num_cuboids=n_cub, num_cylinders=n_cyl)
        spec = mujoco_model._robot_spec(False)
        obs = mujoco_model.obstacle_arrays(scene)
        for i, (c, dm, qt) in enumerate(obs["cuboids"]):
            spec.worldbody.add_geom(name=f"cuboid{i}", type=mujoco.mjtGeom.mjGEOM_BOX, size=dm / 2, pos=c, quat=qt,
                                    contype=mujoco_model.OBSTACLE_BIT, conaffinity=0, margin=0.0, gap=0.0)
        for i, (c, r, h, qt) in enumerate(obs["cylinders"]):
            spec.worldbody.add_geom(name=f"cylinder{i}", type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[r, h / 2, 0.0],
                                    pos=c, quat=qt, contype=mujoco_model.OBSTACLE_BIT, conaffinity=0, margin=0.0,
                                    gap=0.0)
        ref, got = spec.compile(), mujoco_model.build_model(scene)
        assert got.ngeom == robot_geoms + len(obs["cuboids"]) + len(obs["cylinders"])
        for name in ("geom_size", "geom_pos", "geom_quat", "geom_type", "geom_contype", "geom_conaffinity",
                     "body_pos", "body_quat", "mesh_vert", "mesh_face", "jnt_range", "exclude_signature"):
            np.testing.assert_array_equal(getattr(got, name), getattr(ref, name), err_msg=name)
