"""Sphere model and SphereChecker: coverage of MuJoCo's hulls, exact primitive distances,
conservativeness against the mesh check."""
import mujoco
import numpy as np

from socdiff_jax.check import MeshChecker, SphereChecker
from socdiff_jax.check.random_scenes import make_scene, random_configs, random_quat, random_scene
from socdiff_jax.robot import kinematics, panda
from socdiff_jax.robot.spheres import SphereModel, panda_spheres, sphere_centers

IDQ = np.array([1.0, 0, 0, 0])


def test_spheres_cover_mujoco_hull_vertices():
    """Every vertex of MuJoCo's collision hulls (world frame) lies in a sphere of its link."""
    sp = panda_spheres()
    assert 50 <= sp.num_spheres <= 70
    m = MeshChecker(None).model
    d = mujoco.MjData(m)
    robot = kinematics.load_robot()
    rng = np.random.default_rng(0)
    for q in random_configs(rng, 3):
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        centers = np.asarray(sphere_centers(robot, sp, np.asarray(q, np.float32)))
        for g in range(m.ngeom):
            link = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, m.geom_bodyid[g])
            mid = m.geom_dataid[g]
            # The hull MuJoCo collides (graph vertices), else the raw vertices.
            v = m.mesh_vert[m.mesh_vertadr[mid]:m.mesh_vertadr[mid] + m.mesh_vertnum[mid]]
            world = v @ d.geom_xmat[g].reshape(3, 3).T + d.geom_xpos[g]
            mine = np.array([panda.FRAME_NAMES[f] == link for f in sp.frame])
            dist = np.linalg.norm(world[:, None] - centers[mine][None], axis=-1) - sp.radius[mine][None]
            assert np.all(dist.min(axis=1) <= 1e-5), (link, dist.min(axis=1).max())


def test_numba_fk_matches_jax():
    sp = panda_spheres()
    robot = kinematics.load_robot()
    ck = SphereChecker(None)
    k = ck._k
    from socdiff_jax.check.spheres_check import _sphere_world

    q = random_configs(np.random.default_rng(1), 1)[0]
    _sphere_world(q, *k.fk, k.sframe, k.scenter, k.lframe, k.lcenter, k.frames, k.world, k.lworld)
    ref = np.asarray(sphere_centers(robot, sp, np.asarray(q, np.float32)))
    order = np.argsort(np.asarray(sp.frame), kind="stable")
    np.testing.assert_allclose(k.world, ref[order], atol=2e-5)


def _one_sphere(radius):
    """A model of one sphere at the panda_hand origin (env-checked, no self pairs)."""
    return SphereModel(center=np.zeros((1, 3)), radius=np.array([radius]), frame=(panda.FRAME_INDEX["panda_hand"],),
                       self_pairs=(), env=(True,))


def _brute_distance(p, pts):
    return np.min(np.linalg.norm(pts - p, axis=1))


def test_sphere_primitive_tests_against_sampled_distance():
    """Hit iff the sampled solid's nearest point is within the radius (up to sampling error)."""
    robot = kinematics.load_robot()
    p = np.asarray(kinematics.frame_pose(robot, np.asarray(panda.NEUTRAL, np.float32), "panda_hand"))[:3, 3]
    rng = np.random.default_rng(2)
    from socdiff_jax import transforms

    checked = 0
    for _ in range(12):
        q = random_quat(rng)
        R = transforms.quat_to_rotmat(q)
        c = p + rng.normal(size=3) * 0.15
        if rng.uniform() < 0.5:
            dims = rng.uniform(0.05, 0.2, 3)
            u = rng.uniform(-0.5, 0.5, (60000, 3)) * dims
            scene = make_scene(cuboids=[(c, dims, q)])
        else:
            r, h = rng.uniform(0.03, 0.1), rng.uniform(0.05, 0.2)
            a, rr = rng.uniform(0, 2 * np.pi, 60000), r * np.sqrt(rng.uniform(0, 1, 60000))
            u = np.c_[rr * np.cos(a), rr * np.sin(a), rng.uniform(-h / 2, h / 2, 60000)]
            scene = make_scene(cylinders=[(c, r, h, q)])
        dist = _brute_distance(p, u @ R.T + c)
        for radius in (dist - 0.01, dist + 0.01):
            if radius <= 0.005:
                continue
            hit = not SphereChecker(scene, spheres=_one_sphere(radius)).config_report(panda.NEUTRAL[None])["env_free"][0]
            assert hit == (radius > dist), (radius, dist)
            checked += 1
    assert checked >= 10


def test_conservative_vs_mesh():
    rng = np.random.default_rng(4)
    misses, total, mesh_hits = 0, 0, 0
    for _ in range(2):
        scene = random_scene(rng)
        qs = random_configs(rng, 150)
        mesh = MeshChecker(scene).config_report(qs)
        sph = SphereChecker(scene).config_report(qs)
        misses += np.sum(sph["env_free"] & ~mesh["env_free"])
        mesh_hits += np.sum(~mesh["env_free"])
        total += len(qs)
        assert np.array_equal(sph["within_limits"], mesh["within_limits"])
    assert mesh_hits > 10 and misses == 0


def test_self_collision_folded():
    ck = SphereChecker(None)
    r = ck.config_report(np.stack([panda.NEUTRAL, np.zeros(7)]))
    assert r["self_free"][0] and not r["self_free"][1]


def test_motion_valid_catches_segment_collision():
    q0 = panda.NEUTRAL.copy()
    q0[0] = -1.0
    q1 = q0.copy()
    q1[0] = 1.0
    robot = kinematics.load_robot()
    p = np.asarray(kinematics.frame_pose(robot, np.asarray(0.5 * (q0 + q1), np.float32), "panda_hand"))[:3, 3]
    ck = SphereChecker(make_scene(cuboids=[(p, np.full(3, 0.03), IDQ)]))
    assert ck.config_valid(q0) and ck.config_valid(q1) and not ck.config_valid(0.5 * (q0 + q1))
    assert not ck.motion_valid(q0, q1, 0.05)
    assert ck.motion_valid(q0, q0 + 0.01, 0.05)
