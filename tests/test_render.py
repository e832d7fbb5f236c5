"""`socdiff render`: MuJoCo offscreen stills and GIFs of a plan, checked against FK, and the CLI.

The silhouette test renders MuJoCo's segmentation of the robot and compares it with the
viewer's meshes placed by our numpy FK and projected through the renderer's camera: a
shoulder error of 0.2 rad must break the match. Skips when no offscreen GL (EGL/OSMesa) exists.
"""
import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import json

import mujoco
import numpy as np
import pytest
from PIL import Image, ImageDraw

from socdiff_jax import cli
from socdiff_jax.robot import panda
from socdiff_jax.scene import io, render
from socdiff_jax.viewer import build_view

W, H = 160, 120


def _gl_or_skip():
    try:
        return render.gl_backend()
    except RuntimeError as exc:
        pytest.skip(f"no offscreen OpenGL for MuJoCo: {exc}")


def _spec(obstacles=True):
    kw = {}
    if obstacles:
        kw = dict(cuboid_centers=np.array([[0.6, 0.35, 0.2]]), cuboid_dims=np.array([[0.2, 0.2, 0.4]]),
                  cuboid_quats=np.array([[1.0, 0.0, 0.0, 0.0]]), cylinder_centers=np.array([[0.5, -0.4, 0.15]]),
                  cylinder_radii=np.array([0.06]), cylinder_heights=np.array([0.3]),
                  cylinder_quats=np.array([[1.0, 0.0, 0.0, 0.0]]))
    goal = panda.NEUTRAL.copy()
    goal[0] += 0.9
    return io.ProblemSpec(
        scene_type="tabletop", problem_type="neutral_start", start=panda.NEUTRAL.copy(),
        goal_position=np.array([0.5, 0.0, 0.4]), goal_quat_wxyz=np.array([0.0, 1.0, 0.0, 0.0]), goal_q=goal,
        target_volume=io.default_target_volume(np.array([0.5, 0.0, 0.4])), **kw)


def _traj(spec, n=6):
    s = np.linspace(0, 1, n)[:, None]
    return spec.start[None] * (1 - s) + spec.goal_q[None] * s


def _robot_mask(r, seg):
    names = [mujoco.mj_id2name(r.model, mujoco.mjtObj.mjOBJ_GEOM, g) for g in range(r.model.ngeom)]
    return np.isin(seg, [i for i, n in enumerate(names) if n in panda.COLLISION_LINKS])


def _fk_mask(r, q):
    """Viewer meshes at q, placed by numpy FK, projected and filled."""
    img = Image.new("L", (r.width, r.height), 0)
    d = ImageDraw.Draw(img)
    for link in build_view(_spec(False), np.asarray(q)[None]).links:
        p = r.project(link.world_vertices(0))
        for f in link.faces:
            d.polygon([tuple(p[i]) for i in f], fill=255)
    return np.asarray(img) > 0


def _iou(a, b):
    return (a & b).sum() / max((a | b).sum(), 1)


def test_robot_silhouette_matches_numpy_fk():
    _gl_or_skip()
    spec = _spec(False)
    r = render.MujocoRenderer(spec, W, H)
    try:
        rng = np.random.default_rng(0)
        lo, hi = panda.JOINT_LIMITS[:, 0], panda.JOINT_LIMITS[:, 1]
        for q in (panda.NEUTRAL, lo + (hi - lo) * rng.uniform(0.3, 0.7, 7)):
            mj = _robot_mask(r, r.segment(q))
            assert mj.sum() > 300, mj.sum()  # the robot is in view
            iou = _iou(mj, _fk_mask(r, q))
            assert iou > 0.85, iou
            bad = np.asarray(q, np.float64).copy()
            bad[1] += 0.2
            assert _iou(mj, _fk_mask(r, bad)) < 0.8  # the comparison sees a 0.2 rad shoulder error
    finally:
        r.close()


def test_frame_shows_scene_and_path_where_fk_puts_it():
    _gl_or_skip()
    spec = _spec(True)
    w = _traj(spec)
    r = render.MujocoRenderer(spec, W * 2, H * 2)
    try:
        path = render.gripper_path(w)
        img = r.frame(w[-1], ghosts=w[1:-1:2], path=path).astype(int)
        assert img.shape == (H * 2, W * 2, 3)
        assert img.reshape(-1, 3).std(0).min() > 10  # not a uniform picture
        # Magenta (the path colour, lit or not: red and blue high, green low) at the projected path.
        magenta = (img[..., 0] > 120) & (img[..., 2] > 120) & (img[..., 1] < 90)
        mid = (path[:-1] + path[1:]) / 2
        uv = np.round(r.project(mid)).astype(int)
        hits = [magenta[max(v - 2, 0):v + 3, max(u - 2, 0):u + 3].any() for u, v in uv
                if 0 <= u < W * 2 and 0 <= v < H * 2]
        assert len(hits) >= 3 and np.mean(hits) > 0.6, hits
        # The cuboid is where the spec puts it: its centre pixel is the cuboid geom.
        seg = r.segment(w[0])
        cub = mujoco.mj_name2id(r.model, mujoco.mjtObj.mjOBJ_GEOM, "cuboid0")
        u, v = np.round(r.project(spec.cuboid_centers)[0]).astype(int)
        assert seg[v, u] == cub
    finally:
        r.close()


def test_cli_png_gif_and_errors(tmp_path, capsys):
    _gl_or_skip()
    spec = _spec(True)
    io.save_problem(spec, tmp_path / "p.json")
    io.save_trajectory(tmp_path / "t.json", _traj(spec))
    png, gif = tmp_path / "plan.png", tmp_path / "plan.gif"
    assert cli.main(["render", str(tmp_path / "p.json"), str(tmp_path / "t.json"), "--out", str(png),
                     "--width", "96", "--height", "72", "--backend", "mujoco"]) == 0
    im = np.asarray(Image.open(png).convert("RGB"))
    assert im.shape == (72, 96, 3) and im.reshape(-1, 3).std(0).min() > 10
    assert cli.main(["render", str(tmp_path / "p.json"), str(tmp_path / "t.json"), "--out", str(gif),
                     "--frames", "5", "--width", "96", "--height", "72"]) == 0
    g = Image.open(gif)
    assert g.n_frames == 5
    frames = []
    for i in range(5):
        g.seek(i)
        frames.append(np.asarray(g.convert("RGB"), np.int16))
    assert np.abs(frames[0] - frames[-1]).max() > 50  # the robot moved
    assert gif.stat().st_size < 2e6
    assert cli.main(["render", str(tmp_path / "p.json"), "--out", str(tmp_path / "x.bmp")]) == cli.EXIT_BAD_INPUT
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"format": "socdiff.trajectory/1", "waypoints": [[0.0] * 6]}))
    assert cli.main(["render", str(tmp_path / "p.json"), str(bad), "--out", str(png)]) == cli.EXIT_BAD_INPUT
    assert "waypoints" in capsys.readouterr().err


def test_cli_matplotlib_backend(tmp_path):
    spec = _spec(True)
    io.save_problem(spec, tmp_path / "p.json")
    io.save_trajectory(tmp_path / "t.json", _traj(spec))
    png = tmp_path / "m.png"
    assert cli.main(["render", str(tmp_path / "p.json"), "--trajectory", str(tmp_path / "t.json"), "--out", str(png),
                     "--backend", "matplotlib"]) == 0
    im = np.asarray(Image.open(png).convert("RGB"))
    assert im.reshape(-1, 3).std(0).min() > 10


def test_resample_endpoints_and_spacing():
    w = np.cumsum(np.ones((5, 7)), axis=0)
    r = render.resample(w, 9)
    assert np.allclose(r[0], w[0]) and np.allclose(r[-1], w[-1])
    assert np.allclose(np.diff(r, axis=0), 0.5)
