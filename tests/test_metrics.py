"""metrics: SPARC against continuous-spectrum references, path lengths of analytic curves, pose errors."""
import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import numpy as np
import pytest
from scipy import integrate

from socdiff_jax import metrics
from socdiff_jax.robot import panda
from socdiff_jax.scene.io import forward_kinematics_np

RG = panda.FRAME_INDEX["right_gripper"]


def _continuous_sparc(freqs, mag, amp_th=0.05):
    """Arc length of a continuous normalised spectrum given on a fine grid (0 .. last crossing of amp_th)."""
    above = np.flatnonzero(mag >= amp_th)
    f, m = freqs[: above[-1] + 1], mag[: above[-1] + 1]
    # interpolate the crossing itself, so the band edge does not depend on the grid
    f_c = np.interp(amp_th, [mag[above[-1] + 1], mag[above[-1]]], [freqs[above[-1] + 1], freqs[above[-1]]])
    f, m = np.append(f, f_c), np.append(m, amp_th)
    return -np.sum(np.hypot(np.diff(f) / (f[-1] - f[0]), np.diff(m)))


def test_sparc_gaussian_matches_analytic_spectrum():
    # v(t) = exp(-5 t^2): |V(f)| / V(0) = exp(-pi^2 f^2 / 5), known in closed form
    dt = 0.01
    t = np.arange(-1, 1, dt)
    got = metrics.sparc(np.exp(-5 * t ** 2), dt)
    f = np.linspace(0, 2.0, 200001)
    ref = _continuous_sparc(f, np.exp(-np.pi ** 2 * f ** 2 / 5))
    assert got == pytest.approx(ref, abs=5e-3)
    # the SPARC authors' documented example value for this profile
    assert got == pytest.approx(-1.41403, abs=1e-5)


def _minjerk(tau):
    return 30 * tau ** 2 * (1 - tau) ** 2


def _quad_spectrum(v, D, freqs):
    """|int_0^D v(t) exp(-i 2 pi f t) dt| by adaptive quadrature (no FFT), normalised at f = 0."""
    out = []
    for fr in freqs:
        w = 2 * np.pi * fr
        re = integrate.quad(v, 0, D, weight="cos", wvar=w)[0] if fr > 0 else integrate.quad(v, 0, D)[0]
        im = integrate.quad(v, 0, D, weight="sin", wvar=w)[0] if fr > 0 else 0.0
        out.append(np.hypot(re, im))
    out = np.array(out)
    return out / out[0]


def test_sparc_minimum_jerk_profile_matches_quadrature_reference():
    dt, N = metrics.DT, 49  # a 50-waypoint plan has 49 speeds
    D = (N - 1) * dt
    samples = _minjerk(np.arange(N) * dt / D)
    got = metrics.sparc(samples, dt)
    f = np.linspace(0, 3.0, 3001)
    ref = _continuous_sparc(f, _quad_spectrum(lambda t: _minjerk(t / D), D, f))
    assert got == pytest.approx(ref, abs=0.02)
    # about -1.40 for a min-jerk profile by this (SPARC) definition; not -1.6
    assert -1.45 < got < -1.35
    # the same speed shape at another duration / dt has the same SPARC (scale-free)
    assert metrics.sparc(_minjerk(np.linspace(0, 1, 400)), 0.01) == pytest.approx(got, abs=0.02)


def test_sparc_oscillation_is_less_smooth_and_one_sided_agrees_when_smooth():
    dt, N = metrics.DT, 49
    tau = np.linspace(0, 1, N)
    smooth = _minjerk(tau)
    wobbly = smooth * (1 + 0.3 * np.sin(2 * np.pi * 4 * tau))
    assert metrics.sparc(wobbly, dt) < metrics.sparc(smooth, dt) - 0.2
    # a smooth profile has nothing above amp_th past 2.5 Hz: the mirrored band is irrelevant
    assert metrics.sparc(smooth, dt, one_sided=True) == metrics.sparc(smooth, dt)
    # white noise has content everywhere: the mirrored band [6.25, 10] Hz makes it longer
    noise = np.abs(np.random.default_rng(0).normal(size=N)) + 1.0
    assert metrics.sparc(noise, dt) < metrics.sparc(noise, dt, one_sided=True)


def test_sparc_degenerate_inputs():
    assert metrics.sparc(np.zeros(49)) == 0.0
    assert np.isnan(metrics.sparc(np.array([1.0, np.nan, 1.0])))
    # a constant speed: the spectrum is a single lobe; SPARC is finite and negative
    assert -3 < metrics.sparc(np.ones(49)) < 0


def test_path_length_helix():
    r, c, T = 0.3, 0.05, 4 * np.pi
    t = np.linspace(0, T, 20001)
    pts = np.stack([r * np.cos(t), r * np.sin(t), c * t], -1)
    assert metrics.path_length(pts) == pytest.approx(np.sqrt(r ** 2 + c ** 2) * T, rel=1e-7)


def test_ee_path_length_of_base_rotation_is_a_circle():
    # turning joint 1 by a total of `span` moves the gripper on a horizontal circle about the z axis
    H, span = 50, 1.2
    q = np.tile(panda.NEUTRAL, (H, 1))
    q[:, 0] = np.linspace(-0.6, -0.6 + span, H)
    T = forward_kinematics_np(q[:1])[0, RG]
    r = np.hypot(T[0, 3], T[1, 3])
    chord = 2 * r * np.sin(span / (H - 1) / 2) * (H - 1)
    m = metrics.trajectory_metrics(q, T[:3, 3], np.array([1.0, 0, 0, 0]))
    assert m["ee_path_length_m"] == pytest.approx(chord, rel=1e-9)
    assert m["joint_path_length_rad"] == pytest.approx(span, rel=1e-12)
    # the gripper's orientation turns with the base: span in total, in degrees
    assert m["ee_orientation_path_length_deg"] == pytest.approx(np.degrees(span), rel=1e-9)


def _axis_angle(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def _rot_to_quat(R):
    # Shepperd-free version for rotations away from 180 deg (enough for hand-built goals)
    w = np.sqrt(1 + np.trace(R)) / 2
    return np.array([w, (R[2, 1] - R[1, 2]) / (4 * w), (R[0, 2] - R[2, 0]) / (4 * w), (R[1, 0] - R[0, 1]) / (4 * w)])


@pytest.mark.parametrize("angle_deg,offset,flags", [
    (0.0, (0.0, 0.0, 0.0), (True, True, True, True)),
    (20.0, (0.003, 0.004, 0.0), (True, True, False, True)),
    (40.0, (0.0, 0.03, 0.05), (False, False, False, False)),
    (10.0, (0.0, 0.0, -0.02), (False, True, True, True)),
])
def test_pose_errors_of_hand_built_goals(angle_deg, offset, flags):
    q = np.tile(panda.NEUTRAL, (5, 1))
    q[:, 1] += np.linspace(0, 0.3, 5)
    T = forward_kinematics_np(q[-1:])[0, RG]
    R_goal = T[:3, :3] @ _axis_angle([0.3, -0.5, 0.8], np.radians(angle_deg))
    goal_p = T[:3, 3] + np.array(offset)
    m = metrics.trajectory_metrics(q, goal_p, _rot_to_quat(R_goal))
    assert m["position_error_m"] == pytest.approx(np.linalg.norm(offset), abs=1e-9)
    # 1e-4 deg: the FK tables are float32, so R is orthonormal to ~1e-7 only
    assert m["orientation_error_deg"] == pytest.approx(angle_deg, abs=1e-4)
    assert (m["within_1cm"], m["within_5cm"], m["within_15deg"], m["within_30deg"]) == flags


def test_quaternion_angle_sign_invariant_and_matches_rotmat():
    rng = np.random.default_rng(1)
    for _ in range(20):
        a = rng.normal(size=4)
        b = rng.normal(size=4)
        a, b = a / np.linalg.norm(a), b / np.linalg.norm(b)
        ang = metrics.quat_angle_deg(a, b)
        assert metrics.quat_angle_deg(a, -b) == pytest.approx(ang, abs=1e-9)
        Ra, Rb = metrics._quat_to_rotmat(a), metrics._quat_to_rotmat(b)
        assert metrics.rotmat_angle_deg(Ra, Rb) == pytest.approx(ang, abs=1e-6)
        assert 0 <= ang <= 180


def test_nan_trajectory_gives_none_metrics():
    q = np.tile(panda.NEUTRAL, (4, 1))
    q[2, 3] = np.nan
    m = metrics.trajectory_metrics(q, np.zeros(3), np.array([1.0, 0, 0, 0]))
    assert m["finite"] is False and m["sparc_joint"] is None and m["within_5cm"] is False
