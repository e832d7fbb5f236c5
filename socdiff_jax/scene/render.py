"""Matplotlib (Agg) 3D drawing of a problem: obstacles, target / negative volumes, arm poses.

The arm is drawn as a stick figure through the FK frame origins (link0 .. right_gripper),
plus a small gripper fork; start in blue, goal in green, trajectory waypoints in grey.
"""
from __future__ import annotations

import pathlib

import numpy as np

from socdiff_jax import transforms
from socdiff_jax.robot import panda
from socdiff_jax.scene import io
from socdiff_jax.scene.io import ProblemSpec

_BOX_FACES = ((0, 1, 3, 2), (4, 5, 7, 6), (0, 1, 5, 4), (2, 3, 7, 6), (0, 2, 6, 4), (1, 3, 7, 5))
_ARM_FRAMES = tuple(panda.FRAME_INDEX[n] for n in (
    "panda_link0", "panda_link1", "panda_link2", "panda_link3", "panda_link4", "panda_link5",
    "panda_link6", "panda_link7", "panda_link8", "right_gripper",
))


def box_corners(center, dims, quat_wxyz) -> np.ndarray:
    """(8, 3) corners of an oriented box, index bits = (x, y, z) sign."""
    signs = np.array([[(i >> 2) & 1, (i >> 1) & 1, i & 1] for i in range(8)], dtype=np.float64) * 2 - 1
    R = transforms.quat_to_rotmat(np.asarray(quat_wxyz, dtype=np.float64))
    return np.asarray(center) + (signs * np.asarray(dims) / 2) @ R.T


def cylinder_mesh(center, radius, height, quat_wxyz, n: int = 24):
    """(X, Y, Z) surface grids of a cylinder's side, for plot_surface."""
    th = np.linspace(0, 2 * np.pi, n)
    z = np.array([-height / 2, height / 2])
    TH, ZZ = np.meshgrid(th, z)
    local = np.stack([radius * np.cos(TH), radius * np.sin(TH), ZZ], -1)
    R = transforms.quat_to_rotmat(np.asarray(quat_wxyz, dtype=np.float64))
    w = local @ R.T + np.asarray(center)
    return w[..., 0], w[..., 1], w[..., 2]


def _draw_box(ax, corners, face, edge, alpha):
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    polys = [[corners[i] for i in f] for f in _BOX_FACES]
    ax.add_collection3d(Poly3DCollection(polys, facecolor=face, edgecolor=edge, alpha=alpha, linewidths=0.3))


def _draw_arm(ax, q, color, lw=2.5, alpha=1.0, label=None):
    T = io.forward_kinematics_np(np.asarray(q, dtype=np.float64)[None])[0]
    p = T[list(_ARM_FRAMES), :3, 3]
    ax.plot(p[:, 0], p[:, 1], p[:, 2], "-o", color=color, lw=lw, ms=2.5, alpha=alpha, label=label, zorder=10)
    # Gripper fork: the two fingers' tips in the right_gripper frame.
    Trg = T[panda.FRAME_INDEX["right_gripper"]]
    Th = T[panda.FRAME_INDEX["panda_hand"]]
    for side in (-1, 1):
        base = Th[:3, 3] + Th[:3, :3] @ np.array([0.0, side * 0.04, 0.058])
        tip = Th[:3, 3] + Th[:3, :3] @ np.array([0.0, side * 0.04, 0.11])
        ax.plot(*np.stack([Th[:3, 3], base, tip]).T, "-", color=color, lw=lw * 0.7, alpha=alpha)
    return Trg


def _draw_frame(ax, position, quat, length=0.08):
    R = transforms.quat_to_rotmat(np.asarray(quat, dtype=np.float64))
    for k, c in enumerate(("r", "g", "b")):
        e = position + length * R[:, k]
        ax.plot(*np.stack([position, e]).T, color=c, lw=1.5)


def render_problem(spec: ProblemSpec, out_path, *, trajectory: np.ndarray | None = None, title: str | None = None,
                   elev: float = 22.0, azim: float = -160.0, dpi: int = 110) -> pathlib.Path:
    """Draw a problem (and optionally a trajectory (H, 7)) to a PNG; returns the path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(8, 7))
    ax = fig.add_subplot(111, projection="3d")
    ax.computed_zorder = False  # draw in call order: the arms stay visible in front of the boxes
    ob = io.filtered_obstacles(spec)
    pts = [np.zeros((1, 3))]
    for c, d, q in zip(ob["cuboid_centers"], ob["cuboid_dims"], ob["cuboid_quats"]):
        corners = box_corners(c, d, q)
        _draw_box(ax, corners, "tan", "saddlebrown", 0.18)
        pts.append(corners)
    for c, r, h, q in zip(ob["cylinder_centers"], ob["cylinder_radii"], ob["cylinder_heights"], ob["cylinder_quats"]):
        X, Y, Z = cylinder_mesh(c, r, h, q)
        ax.plot_surface(X, Y, Z, color="peru", alpha=0.5, linewidth=0)
        pts.append(np.stack([X.ravel(), Y.ravel(), Z.ravel()], -1))
    tv = spec.target_volume
    _draw_box(ax, box_corners(tv.center, tv.dims, tv.quat_wxyz), "limegreen", "green", 0.25)
    for b in spec.negative_volumes:
        _draw_box(ax, box_corners(b.center, b.dims, b.quat_wxyz), "red", "darkred", 0.08)
    if trajectory is not None:
        w = np.asarray(trajectory, dtype=np.float64)
        step = max(1, len(w) // 10)
        for q in w[1:-1:step]:
            _draw_arm(ax, q, "grey", lw=1.0, alpha=0.35)
        ee = io.forward_kinematics_np(w)[:, panda.FRAME_INDEX["right_gripper"], :3, 3]
        ax.plot(ee[:, 0], ee[:, 1], ee[:, 2], "-", color="purple", lw=1.5, label="gripper path")
    _draw_arm(ax, spec.start, "royalblue", label="start")
    if spec.goal_q is not None:
        _draw_arm(ax, spec.goal_q, "seagreen", label="goal")
    _draw_frame(ax, spec.goal_position, spec.goal_quat_wxyz)
    # Equal aspect over the robot's workspace and the obstacles near it.
    allp = np.concatenate(pts)
    lo = np.maximum(allp.min(0), [-0.9, -1.0, -0.05])
    hi = np.minimum(allp.max(0), [1.4, 1.0, 1.2])
    lo, hi = np.minimum(lo, [-0.2, -0.5, 0.0]), np.maximum(hi, [0.9, 0.5, 0.9])
    c, half = (lo + hi) / 2, (hi - lo).max() / 2
    ax.set_xlim(c[0] - half, c[0] + half)
    ax.set_ylim(c[1] - half, c[1] + half)
    ax.set_zlim(max(c[2] - half, -0.05), max(c[2] - half, -0.05) + 2 * half)
    ax.set_box_aspect((1, 1, 1))
    ax.view_init(elev=elev, azim=azim)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.legend(loc="upper left", fontsize=8)
    ax.set_title(title or f"{spec.scene_type} / {spec.problem_type}")
    out_path = pathlib.Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_path, dpi=dpi, bbox_inches="tight")
    plt.close(fig)
    return out_path
