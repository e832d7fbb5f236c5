"""check_problem report fields, against MuJoCo's own body poses as the FK reference."""
import json

import mujoco
import numpy as np

from socdiff_jax import transforms
from socdiff_jax.check import MeshChecker, check_problem_arrays
from socdiff_jax.check.random_scenes import make_scene
from socdiff_jax.robot import panda

IDQ = np.array([1.0, 0, 0, 0])


def _mujoco_right_gripper(q):
    """Reference right_gripper pose: MuJoCo's panda_link8 body pose times the URDF offset."""
    m = MeshChecker(None).model
    d = mujoco.MjData(m)
    d.qpos[:] = q
    mujoco.mj_kinematics(m, d)
    b = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "panda_link8")
    T8 = transforms.make_transform(d.xmat[b].reshape(3, 3).copy(), d.xpos[b].copy())
    T_off = transforms.make_transform(transforms.rpy_to_rotmat(panda.RIGHT_GRIPPER_RPY), panda.RIGHT_GRIPPER_XYZ)
    return T8 @ T_off


def _traj():
    q1 = panda.NEUTRAL.copy()
    q1[0] += 0.3
    return np.linspace(panda.NEUTRAL, q1, 8)


def _goal(traj):
    T = _mujoco_right_gripper(traj[-1])
    return T[:3, 3], transforms.rotmat_to_quat(T[:3, :3])


def test_report_success_and_fields():
    traj = _traj()
    p, quat = _goal(traj)
    r = check_problem_arrays(traj, goal_position=p, goal_quat=quat, start=traj[0],
                             target_volume=(p, np.full(3, 0.05), IDQ), negative_volumes=[])
    json.dumps(r)  # JSON-serialisable
    for k in ("collision_free", "first_collision", "self_collision_free", "within_joint_limits",
              "position_error_m", "orientation_error_deg", "in_target_volume", "outside_negative_volumes",
              "success_paper", "success_mpinets"):
        assert k in r
    assert r["position_error_m"] < 1e-5 and r["orientation_error_deg"] < 0.05
    assert r["success_paper"] and r["success_mpinets"] and r["first_collision"] is None
    assert r["start_deviation_rad"] == 0.0


def test_report_goal_misses_and_volumes():
    traj = _traj()
    p, quat = _goal(traj)
    # 2 cm off: position fails; paper criterion still passes.
    r = check_problem_arrays(traj, goal_position=p + [0.02, 0, 0], goal_quat=quat)
    assert abs(r["position_error_m"] - 0.02) < 1e-5
    assert r["success_paper"] and not r["success_mpinets"]
    # 20 degrees about z: orientation fails.
    R = transforms.quat_to_rotmat(quat) @ transforms.axis_angle_to_rotmat(np.array([0, 0, 1.0]), np.radians(20))
    r = check_problem_arrays(traj, goal_position=p, goal_quat=transforms.rotmat_to_quat(R))
    assert abs(r["orientation_error_deg"] - 20) < 0.05 and not r["success_mpinets"]
    # Target volume elsewhere, and a negative volume around the gripper.
    r = check_problem_arrays(traj, goal_position=p, goal_quat=quat, target_volume=(p + 0.2, np.full(3, 0.05), IDQ))
    assert not r["in_target_volume"] and not r["success_mpinets"]
    r = check_problem_arrays(traj, goal_position=p, goal_quat=quat, negative_volumes=[(p, np.full(3, 0.1), IDQ)])
    assert not r["outside_negative_volumes"] and not r["success_mpinets"] and r["success_paper"]


def test_report_collision_and_limits():
    traj = _traj()
    p, quat = _goal(traj)
    # A block around the gripper's final pose (below it): env collision at the last waypoint region.
    T_hand = _mujoco_right_gripper(traj[4])
    scene = make_scene(cuboids=[(T_hand[:3, 3] - T_hand[:3, 2] * 0.08, np.full(3, 0.04), IDQ)])
    r = check_problem_arrays(traj, goal_position=p, goal_quat=quat, scene=scene)
    assert not r["collision_free"] and not r["success_paper"] and not r["success_mpinets"]
    assert r["first_collision"]["pair"][0] == "cuboid0" or r["first_collision"]["pair"][1] == "cuboid0"
    assert 0 <= r["first_collision"]["waypoint"] <= 4
    bad = traj.copy()
    bad[3, 3] = 0.1  # joint 4 above its upper limit, and no self-collision there
    r = check_problem_arrays(bad, goal_position=p, goal_quat=quat)
    assert not r["within_joint_limits"] and not r["success_mpinets"]


def test_waypoint_only_verdicts_are_mpinets_literal_rule():
    """A post that only the segment between two waypoints passes through: the criteria fail, their
    waypoint-only readings (M-pi-nets' "no collision at any waypoint") pass. A post at a waypoint fails both."""
    q0, q1 = panda.NEUTRAL.copy(), panda.NEUTRAL.copy()
    q0[0], q1[0] = -1.0, 1.0
    traj = np.stack([q0, q1])
    p, quat = _goal(traj)
    mid = _mujoco_right_gripper(0.5 * (q0 + q1))[:3, 3]
    post = make_scene(cuboids=[(mid, np.full(3, 0.03), IDQ)])
    r = check_problem_arrays(traj, goal_position=p, goal_quat=quat, scene=post)
    assert not r["collision_free"] and not r["success_paper"] and not r["success_mpinets"]
    assert r["collision_free_at_waypoints"] and r["self_collision_free_at_waypoints"]
    assert r["success_paper_waypoints"] and r["success_mpinets_waypoints"]
    at_goal = make_scene(cuboids=[(_mujoco_right_gripper(q1)[:3, 3], np.full(3, 0.08), IDQ)])
    r = check_problem_arrays(traj, goal_position=p, goal_quat=quat, scene=at_goal)
    assert not r["collision_free_at_waypoints"] and not r["success_paper_waypoints"]
    r = check_problem_arrays(traj, goal_position=p + [0.02, 0, 0], goal_quat=quat, scene=post)  # misses the goal
    assert r["success_paper_waypoints"] and not r["success_mpinets_waypoints"]
    free = check_problem_arrays(_traj(), goal_position=_goal(_traj())[0], goal_quat=_goal(_traj())[1])
    assert free["success_paper"] and free["success_paper_waypoints"] and free["success_mpinets_waypoints"]


def test_cli_check(tmp_path, capsys):
    from socdiff_jax import cli
    from socdiff_jax.scene import io

    traj = _traj()
    p, quat = _goal(traj)
    spec = io.ProblemSpec(scene_type="tabletop", problem_type="neutral_start", start=traj[0], goal_position=p,
                          goal_quat_wxyz=quat, goal_q=None,
                          target_volume=io.Box(center=p, dims=np.full(3, 0.05), quat_wxyz=IDQ),
                          cuboid_centers=np.array([[0.0, 0.8, 0.3]]), cuboid_dims=np.full((1, 3), 0.1),
                          cuboid_quats=IDQ[None])
    io.save_problem(spec, tmp_path / "p.json")
    io.save_trajectory(tmp_path / "t.json", traj)
    assert cli.main(["check", str(tmp_path / "p.json"), str(tmp_path / "t.json")]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["success_mpinets"] and out["collision_free"]


def test_right_gripper_pose_is_host_fk_without_device_work():
    # the report's FK runs on the host in float64: evaluate scores a chunk while the next chunk's chain runs,
    # and a JAX call here would wait behind that chain (NOTES row 28). It agrees with JAX's FK and MuJoCo's.
    import jax

    from socdiff_jax.check import report
    from socdiff_jax.check.random_scenes import random_configs
    from socdiff_jax.robot import kinematics

    robot = kinematics.load_robot()
    for q in random_configs(np.random.default_rng(1), 6):
        with jax.transfer_guard("disallow"):  # no host-to-device transfer, so no JAX computation on the input
            T = report.right_gripper_pose(q)
        assert T.dtype == np.float64 and T.shape == (4, 4)
        np.testing.assert_allclose(T, np.asarray(kinematics.frame_pose(robot, q.astype(np.float32))), atol=2e-6)
        np.testing.assert_allclose(T, _mujoco_right_gripper(q), atol=1e-6)
    traj = _traj()
    p, quat = _goal(traj)
    with jax.transfer_guard("disallow"):  # the whole report: mesh check, FK and volumes on the host
        rep = check_problem_arrays(traj, goal_position=p, goal_quat=quat)
    assert rep["success_mpinets"] and rep["position_error_m"] < 1e-6
    import pytest

    with pytest.raises(ValueError, match="shape"):
        report.right_gripper_pose(np.zeros(6))
