"""M-pi-nets' per-trajectory metrics, pure numpy.

Definitions (M-pi-nets' evaluator, docs: /work/shared/reference/mpinets_benchmark.md):
- position error: |p_final - p_goal| (m) of the right_gripper frame at the last waypoint;
- orientation error: geodesic angle (deg, in [0, 180]) between final and goal rotations;
- within 1 cm / 5 cm / 15 deg / 30 deg: strict `<` on those errors;
- SPARC: spectral arc length of a speed profile sampled every `dt` (0.08 s), applied to
  the joint-space speed |dq/dt| (rad/s, Euclidean over the 7 joints) and to the
  right_gripper's Cartesian speed |dp/dt| (m/s): both are reported; M-pi-nets' "is smooth" flag = both < -1.6 (as their code computes
  it, although a more negative SPARC means a less smooth profile);
- end-effector path length: sum of distances between consecutive right_gripper positions (m),
  and the orientation path length (sum of consecutive geodesic angles, deg);
- joint path length: sum of Euclidean joint-space distances between consecutive waypoints (rad).
"""
from __future__ import annotations

import numpy as np

from socdiff_jax.robot import panda

#: Time between waypoints (s), as M-pi-nets' evaluation of 50-waypoint plans.
DT = 0.08
#: SPARC parameters (Balasubramanian et al. 2015; M-pi-nets' values).
SPARC_PADLEVEL = 4
SPARC_FC = 10.0
SPARC_AMP_TH = 0.05
#: M-pi-nets calls a trajectory smooth when both SPARCs are below this.
SMOOTH_THRESHOLD = -1.6
POSITION_THRESHOLDS_M = (0.01, 0.05)
ORIENTATION_THRESHOLDS_DEG = (15.0, 30.0)


def sparc(speed: np.ndarray, dt: float = DT, *, padlevel: int = SPARC_PADLEVEL, fc: float = SPARC_FC,
          amp_th: float = SPARC_AMP_TH, one_sided: bool = False) -> float:
    """Spectral arc length of a speed profile (N,) sampled every dt seconds (<= 0; 0 if no motion).

    The magnitude spectrum |V(f)| of the profile, zero-padded to 2^(ceil(log2 N) + padlevel)
    points, is normalised by its maximum; frequencies above `fc` are dropped, then the band
    is trimmed to the first..last bins with |V| >= amp_th; the result is minus the arc length
    of the curve (f / f_band, |V|) over that band, f_band = its width.

    `one_sided=False` takes frequencies on [0, fs) as M-pi-nets (and the SPARC authors' code)
    do: at dt = 0.08 s (fs = 12.5 Hz) the 10 Hz cut-off is above Nyquist (6.25 Hz), so bins in
    [6.25, 10] Hz are the mirror of [2.5, 6.25] Hz; they only enter when the profile has content
    >= amp_th above 2.5 Hz. `one_sided=True` cuts at min(fc, fs / 2) instead.
    """
    v = np.asarray(speed, dtype=np.float64).reshape(-1)
    assert v.ndim == 1 and v.size >= 2, v.shape
    if not np.all(np.isfinite(v)):
        return float("nan")
    if np.allclose(v, 0.0):
        return 0.0  # no motion: M-pi-nets' convention
    fs = 1.0 / dt
    nfft = int(2 ** (np.ceil(np.log2(v.size)) + padlevel))
    f = np.arange(nfft) * (fs / nfft)
    mag = np.abs(np.fft.fft(v, nfft))
    mag = mag / mag.max()
    cut = min(fc, fs / 2) if one_sided else fc
    keep = f <= cut
    f, mag = f[keep], mag[keep]
    above = np.flatnonzero(mag >= amp_th)
    f, mag = f[above[0]: above[-1] + 1], mag[above[0]: above[-1] + 1]
    if f.size < 2:
        return 0.0  # a single bin above the threshold: a flat (maximally smooth) spectrum
    df = np.diff(f) / (f[-1] - f[0])
    return float(-np.sum(np.sqrt(df ** 2 + np.diff(mag) ** 2)))


def speed_profile(points: np.ndarray, dt: float = DT) -> np.ndarray:
    """(H, n) positions -> (H-1,) speeds |x_{i+1} - x_i| / dt."""
    x = np.asarray(points, dtype=np.float64)
    assert x.ndim == 2 and x.shape[0] >= 2, x.shape
    return np.linalg.norm(np.diff(x, axis=0), axis=1) / dt


def path_length(points: np.ndarray) -> float:
    """(H, n) points -> sum of Euclidean distances between consecutive points."""
    x = np.asarray(points, dtype=np.float64)
    assert x.ndim == 2, x.shape
    return float(np.sum(np.linalg.norm(np.diff(x, axis=0), axis=1)))


def quat_angle_deg(q_a: np.ndarray, q_b: np.ndarray) -> np.ndarray:
    """Geodesic angle (deg, [0, 180]) between unit quaternions (..., 4) wxyz (either sign)."""
    a = np.asarray(q_a, dtype=np.float64)
    b = np.asarray(q_b, dtype=np.float64)
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    # |<a, b>| = cos(theta / 2); arctan2 of the orthogonal part stays accurate near 0 and 180 deg.
    dot = np.abs(np.sum(a * b, axis=-1))
    orth = np.linalg.norm(b - np.sum(a * b, axis=-1, keepdims=True) * a, axis=-1)
    return np.degrees(2.0 * np.arctan2(orth, dot))


def rotmat_angle_deg(R_a: np.ndarray, R_b: np.ndarray) -> np.ndarray:
    """Geodesic angle (deg) between rotation matrices (..., 3, 3)."""
    R = np.swapaxes(np.asarray(R_a, np.float64), -1, -2) @ np.asarray(R_b, np.float64)
    # angle = atan2(|axis * sin|, cos): stable at both ends, unlike arccos((tr - 1) / 2).
    s = 0.5 * np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1)
    c = 0.5 * (np.trace(R, axis1=-2, axis2=-1) - 1.0)
    return np.degrees(np.arctan2(np.linalg.norm(s, axis=-1), c))


def _quat_to_rotmat(q: np.ndarray) -> np.ndarray:
    w, x, y, z = np.asarray(q, np.float64) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def right_gripper_poses(waypoints: np.ndarray) -> np.ndarray:
    """(H, 7) -> T_world_right_gripper (H, 4, 4) by numpy forward kinematics."""
    from socdiff_jax.scene.io import forward_kinematics_np

    w = np.asarray(waypoints, dtype=np.float64)
    assert w.ndim == 2 and w.shape[1] == panda.DOF, w.shape
    return forward_kinematics_np(w)[:, panda.FRAME_INDEX["right_gripper"]]


def pose_errors(T_final: np.ndarray, goal_position: np.ndarray, goal_quat_wxyz: np.ndarray) -> tuple[float, float]:
    """(position error m, orientation error deg) of a (4, 4) pose against a goal pose."""
    T = np.asarray(T_final, np.float64)
    assert T.shape == (4, 4), T.shape
    pos = float(np.linalg.norm(T[:3, 3] - np.asarray(goal_position, np.float64)))
    ori = float(rotmat_angle_deg(T[:3, :3], _quat_to_rotmat(goal_quat_wxyz)))
    return pos, ori


def _finite_or_none(x):
    return float(x) if np.isfinite(x) else None


def trajectory_metrics(waypoints: np.ndarray, goal_position: np.ndarray, goal_quat_wxyz: np.ndarray,
                       dt: float = DT, *, poses: np.ndarray | None = None) -> dict:
    """All per-trajectory metrics of waypoints (H, 7) against a right_gripper goal pose (JSON-able).

    Non-finite values (a NaN trajectory) become None. `poses` (H, 4, 4) skips the FK.
    """
    w = np.asarray(waypoints, dtype=np.float64)
    assert w.ndim == 2 and w.shape[1] == panda.DOF and w.shape[0] >= 2, w.shape
    if not np.all(np.isfinite(w)):
        keys = ("position_error_m", "orientation_error_deg", "sparc_joint", "sparc_ee", "ee_path_length_m",
                "ee_orientation_path_length_deg", "joint_path_length_rad")
        out = {k: None for k in keys}
        out.update({f"within_{round(t * 100)}cm": False for t in POSITION_THRESHOLDS_M})
        out.update({f"within_{int(t)}deg": False for t in ORIENTATION_THRESHOLDS_DEG})
        out["mpinets_is_smooth"] = False
        out["finite"] = False
        return out
    T = right_gripper_poses(w) if poses is None else np.asarray(poses, np.float64)
    assert T.shape == (w.shape[0], 4, 4), T.shape
    pos_err, ori_err = pose_errors(T[-1], goal_position, goal_quat_wxyz)
    p = T[:, :3, 3]
    s_joint = sparc(speed_profile(w, dt), dt)
    s_ee = sparc(speed_profile(p, dt), dt)
    out = {
        "position_error_m": pos_err,
        "orientation_error_deg": ori_err,
        **{f"within_{round(t * 100)}cm": bool(pos_err < t) for t in POSITION_THRESHOLDS_M},
        **{f"within_{int(t)}deg": bool(ori_err < t) for t in ORIENTATION_THRESHOLDS_DEG},
        "sparc_joint": _finite_or_none(s_joint),
        "sparc_ee": _finite_or_none(s_ee),
        "mpinets_is_smooth": bool(s_joint < SMOOTH_THRESHOLD and s_ee < SMOOTH_THRESHOLD),
        "ee_path_length_m": path_length(p),
        "ee_orientation_path_length_deg": float(np.sum(rotmat_angle_deg(T[:-1, :3, :3], T[1:, :3, :3]))),
        "joint_path_length_rad": path_length(w),
        "finite": True,
    }
    return out
