"""Forward kinematics against MuJoCo's and pytorch-kinematics' reading of the same URDF."""
from __future__ import annotations


import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mujoco_reference import raw_panda_model

from socdiff_jax.robot import panda
from socdiff_jax.robot.kinematics import forward_kinematics, frame_pose, load_robot

N_CONFIGS = 1000
URDF_FRAMES = panda.FRAME_NAMES[:-1]  # every frame but right_gripper is a URDF link


def _configs(n=N_CONFIGS, seed=0):
    lo, hi = panda.JOINT_LIMITS[:, 0], panda.JOINT_LIMITS[:, 1]
    return np.random.default_rng(seed).uniform(lo, hi, size=(n, 7))


def _right_gripper_from_link8(T_link8):
    """right_gripper = link8 then xyz (0, 0, 0.1), rpy (0, 0, 3 pi / 4) (M-pi-nets' definition)."""
    c, s = np.cos(3 * np.pi / 4), np.sin(3 * np.pi / 4)
    T = np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0.1], [0, 0, 0, 1]])
    return T_link8 @ T


def _mujoco_poses(qs):
    """(N, F, 4, 4) poses of every FRAME_NAMES frame from MuJoCo's own kinematics (float64)."""
    import mujoco

    m = raw_panda_model()
    d = mujoco.MjData(m)
    arm = [m.joint(f"panda_joint{i}").qposadr[0] for i in range(1, 8)]
    fingers = [m.joint(n).qposadr[0] for n in ("panda_finger_joint1", "panda_finger_joint2")]
    bodies = [m.body(name).id for name in URDF_FRAMES]
    out = np.zeros((len(qs), len(panda.FRAME_NAMES), 4, 4))
    out[..., 3, 3] = 1.0
    for n, q in enumerate(qs):
        d.qpos[arm] = q
        d.qpos[fingers] = panda.FINGER_OPENING
        mujoco.mj_kinematics(m, d)
        out[n, :-1, :3, :3] = d.xmat[bodies].reshape(-1, 3, 3)
        out[n, :-1, :3, 3] = d.xpos[bodies]
        out[n, -1] = _right_gripper_from_link8(out[n, panda.FRAME_INDEX["panda_link8"]])
    return out


def _pytorch_kinematics_poses(qs):
    """(N, F, 4, 4) poses from pytorch-kinematics' URDF chain (float64)."""
    import pytorch_kinematics as pk
    import torch

    chain = pk.build_chain_from_urdf(panda.urdf_path().read_bytes()).to(dtype=torch.float64)
    names = chain.get_joint_parameter_names()
    th = np.zeros((len(qs), len(names)))
    for j in range(7):
        th[:, names.index(f"panda_joint{j + 1}")] = qs[:, j]
    for name in ("panda_finger_joint1", "panda_finger_joint2"):
        th[:, names.index(name)] = panda.FINGER_OPENING
    fk = chain.forward_kinematics(torch.as_tensor(th))
    out = np.stack([fk[name].get_matrix().numpy() for name in URDF_FRAMES], axis=1)
    rg = _right_gripper_from_link8(out[:, panda.FRAME_INDEX["panda_link8"]])
    return np.concatenate([out, rg[:, None]], axis=1)


def _ours(qs, dtype):
    robot = load_robot(dtype)
    assert robot.T_parent_origin.dtype == dtype
    fk = jax.jit(jax.vmap(lambda q: forward_kinematics(robot, q)))
    return np.asarray(fk(jnp.asarray(qs, dtype)), np.float64)


def _max_errors(T, T_ref):
    """(max position error m, max rotation error rad) over all configurations and frames.

    The rotation error is ||R - R_ref||_F / sqrt(2), which equals the angle to first order.
    The trace/arccos angle is not used: pytorch-kinematics builds its rotations in float32
    (det off by ~1e-8), which alone shifts the trace by ~3e-8, i.e. a fake 2e-4 rad.
    """
    pos = np.linalg.norm(T[..., :3, 3] - T_ref[..., :3, 3], axis=-1)
    rot = np.linalg.norm(T[..., :3, :3] - T_ref[..., :3, :3], axis=(-2, -1)) / np.sqrt(2)
    return float(pos.max()), float(rot.max())


@pytest.fixture(scope="module")
def configs():
    return _configs()


@pytest.fixture(scope="module")
def mujoco_ref(configs):
    return _mujoco_poses(configs)


@pytest.fixture(scope="module")
def ours64(configs):
    with jax.enable_x64(True):
        return _ours(configs, jnp.float64)


@pytest.mark.parametrize("reference", ["mujoco", "pytorch_kinematics"])
def test_fk_float64_matches_reference(reference, configs, mujoco_ref, ours64):
    T_ref = mujoco_ref if reference == "mujoco" else _pytorch_kinematics_poses(configs)
    pos, rot = _max_errors(ours64, T_ref)
    print(f"{reference} float64: max position error {pos:.2e} m, rotation {rot:.2e} rad")
    assert pos < 1e-6 and rot < 1e-6


def test_fk_float32_matches_mujoco(configs, mujoco_ref):
    pos, rot = _max_errors(_ours(configs, jnp.float32), mujoco_ref)
    print(f"mujoco float32: max position error {pos:.2e} m, rotation {rot:.2e} rad")
    assert pos < 1e-4 and rot < 1e-4


def test_references_agree_at_home():
    """Sanity of the references themselves: hand at q = 0 is (0.088, 0, 0.926) in both."""
    q = np.zeros((1, 7))
    for T in (_mujoco_poses(q), _pytorch_kinematics_poses(q)):
        np.testing.assert_allclose(T[0, panda.FRAME_INDEX["panda_hand"], :3, 3], (0.088, 0, 0.926), atol=1e-9)


def test_grad_matches_finite_differences_float64():
    with jax.enable_x64(True):
        robot = load_robot(jnp.float64)
        w = jnp.asarray(np.random.default_rng(1).normal(size=(len(panda.FRAME_NAMES), 3)))

        @jax.jit
        def f(q):
            return jnp.sum(w * forward_kinematics(robot, q)[:, :3, 3])

        q = jnp.asarray(_configs(1, seed=2)[0])
        g = jax.jit(jax.grad(f))(q)
        eps = 1e-6
        fd = np.array([(f(q + eps * e) - f(q - eps * e)) / (2 * eps) for e in jnp.eye(7)])
        np.testing.assert_allclose(np.asarray(g), fd, atol=1e-7)
        # Forward and reverse mode agree on the full pose Jacobian of one frame.
        pose = lambda q: frame_pose(robot, q, "right_gripper")[:3, :]
        np.testing.assert_allclose(np.asarray(jax.jit(jax.jacfwd(pose))(q)), np.asarray(jax.jit(jax.jacrev(pose))(q)), atol=1e-12)


def test_vmap_equals_loop_and_frame_pose():
    robot = load_robot()
    qs = jnp.asarray(_configs(3, seed=3), jnp.float32)
    batched = jax.jit(jax.vmap(lambda q: forward_kinematics(robot, q)))(qs)
    assert batched.shape == (3, len(panda.FRAME_NAMES), 4, 4)
    single = jax.jit(lambda q: forward_kinematics(robot, q))
    for q, T in zip(qs, batched):
        np.testing.assert_allclose(np.asarray(single(q)), np.asarray(T), atol=1e-6)
    np.testing.assert_allclose(
        np.asarray(frame_pose(robot, qs[0], "panda_hand")), np.asarray(batched[0, panda.FRAME_INDEX["panda_hand"]]), atol=1e-6
    )


def test_load_robot_float64_not_poisoned_by_x64_off():
    """Regression: load_robot(float64) called with x64 off used to be cached as float32."""
    load_robot(jnp.float64)  # x64 off: float32 arrays (jax truncates), must not be cached for later
    with jax.enable_x64(True):
        assert load_robot(jnp.float64).T_parent_origin.dtype == jnp.float64
    assert load_robot().T_parent_origin.dtype == jnp.float32
