"""Drawings of a problem and a plan: matplotlib (Agg) stick figures and MuJoCo offscreen renders.

matplotlib (`render_problem`): the arm as a stick figure through the FK frame origins
(link0 .. right_gripper) plus a small gripper fork; start in blue, goal in green, trajectory
waypoints in grey. Needs no OpenGL.

MuJoCo (`MujocoRenderer`, `render_plan_png`, `render_plan_frames`, `save_animation`): the
mesh checker's model (`check.mujoco_model.build_spec`) with colours, a floor and the
target / negative volumes added as drawing-only geoms, rendered offscreen through EGL or
OSMesa (`MUJOCO_GL`); the GL context is made here, so it works whether or not mujoco was
imported before MUJOCO_GL was set.
"""
from __future__ import annotations

import dataclasses
import functools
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
    fmt = out_path.suffix.lstrip(".").lower() or "png"
    io.atomic_write(out_path, lambda f: fig.savefig(f, format=fmt, dpi=dpi, bbox_inches="tight"), mode="wb")
    plt.close(fig)
    return out_path


# ============================================================================= MuJoCo offscreen

#: RGBA (0..1) of what the MuJoCo renderer draws; tests look for some of them.
MJ_RGBA = {
    "robot": (0.85, 0.86, 0.90, 1.0),
    "hand": (0.25, 0.25, 0.30, 1.0),
    "cuboid": (0.72, 0.55, 0.36, 1.0),
    "cylinder": (0.65, 0.38, 0.18, 1.0),
    "target": (0.15, 0.85, 0.15, 0.35),
    "negative": (0.90, 0.10, 0.10, 0.15),
    "path": (0.85, 0.0, 0.85, 1.0),
    "ghost_alpha": 0.25,
}
#: GL back ends tried in order when MUJOCO_GL does not name one (OSMesa: apt libosmesa6).
GL_BACKENDS = ("egl", "osmesa")


@dataclasses.dataclass(frozen=True)
class MjCamera:
    """MuJoCo free camera.

    Attributes:
      lookat: (3,) m; distance: m; azimuth, elevation: deg (MuJoCo's convention, elevation < 0 looks down).
    """

    lookat: tuple = (0.35, 0.0, 0.35)
    distance: float = 2.1
    azimuth: float = -30.0
    elevation: float = -22.0


_GL_PROBE = ("import os, sys; os.environ['PYOPENGL_PLATFORM'] = sys.argv[1]; import importlib; "
             "c = importlib.import_module('mujoco.' + sys.argv[1]).GLContext(8, 8); c.make_current()")


@functools.lru_cache(maxsize=1)
def gl_backend() -> str:
    """The offscreen GL back end to use: MUJOCO_GL if it names one, else the first of GL_BACKENDS that works."""
    import os
    import subprocess
    import sys

    wanted = os.environ.get("MUJOCO_GL", "").lower().strip()
    if wanted in GL_BACKENDS:
        return wanted
    platform = os.environ.get("PYOPENGL_PLATFORM", "")
    if "OpenGL.platform" in sys.modules and platform in GL_BACKENDS:
        return platform  # PyOpenGL is loaded already, on this platform, for good
    # PyOpenGL binds its platform once, on first import, and a failed EGL start can leave it
    # unusable for OSMesa: so each back end is tried in a child process first.
    errors = []
    for backend in GL_BACKENDS:
        try:
            r = subprocess.run([sys.executable, "-c", _GL_PROBE, backend], capture_output=True, text=True,
                               timeout=120, check=False)
        except subprocess.TimeoutExpired:
            errors.append(f"{backend}: timed out")
            continue
        if r.returncode == 0:
            return backend
        errors.append(f"{backend}: " + (r.stderr.strip().splitlines() or ["failed"])[-1])
    raise RuntimeError("no offscreen OpenGL for MuJoCo (" + "; ".join(errors) + "); on Debian/Ubuntu "
                       "`apt-get install -y libosmesa6` (OSMesa) or `libegl1 libegl-mesa0 libgl1-mesa-dri` (EGL)")


def _gl_context(width: int, height: int):
    """(GL context made current, back end name) for offscreen rendering (see `gl_backend`)."""
    import os

    backend = gl_backend()
    platform = os.environ.get("PYOPENGL_PLATFORM")
    if platform and platform != backend:
        raise RuntimeError(f"PYOPENGL_PLATFORM={platform} but the MuJoCo GL back end is {backend}: unset one")
    os.environ["PYOPENGL_PLATFORM"] = backend  # before PyOpenGL's first import, which binds it
    if backend == "egl":
        from mujoco.egl import GLContext
    else:
        from mujoco.osmesa import GLContext
    ctx = GLContext(width, height)
    ctx.make_current()
    return ctx, backend


def mujoco_scene_model(spec: ProblemSpec, width: int = 480, height: int = 360):
    """MjModel of the problem for drawing: the mesh checker's Panda + obstacles, coloured, with floor and volumes."""
    import mujoco

    from socdiff_jax.check import mujoco_model

    ms = mujoco_model.build_spec(io.scene_from_spec(spec))
    # The checker's spec discards visual-only elements; keep ours (floor, volumes, textures).
    ms.compiler.discardvisual = False
    for g in ms.geoms:
        name = g.name or ""
        if name in panda.COLLISION_LINKS:
            g.rgba = MJ_RGBA["hand"] if name in ("panda_hand", "panda_leftfinger", "panda_rightfinger") \
                else MJ_RGBA["robot"]
        elif name.startswith("cuboid"):
            g.rgba = MJ_RGBA["cuboid"]
        elif name.startswith("cylinder"):
            g.rgba = MJ_RGBA["cylinder"]
    world = ms.worldbody
    ms.add_texture(name="sky", type=mujoco.mjtTexture.mjTEXTURE_SKYBOX, builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT,
                   rgb1=[0.95, 0.96, 1.0], rgb2=[0.75, 0.80, 0.88], width=64, height=64)
    ms.add_texture(name="grid", type=mujoco.mjtTexture.mjTEXTURE_2D, builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
                   rgb1=[0.93, 0.93, 0.94], rgb2=[0.85, 0.85, 0.87], width=64, height=64)
    mat = ms.add_material(name="floor", texrepeat=[8, 8], reflectance=0.0, emission=0.5)
    mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "grid"
    # Drawing-only geoms: contype = conaffinity = 0, so the model still means what the checker means.
    world.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[1.5, 1.5, 0.01], pos=[0.3, 0.0, -0.001],
                   material="floor", contype=0, conaffinity=0)
    tv = spec.target_volume
    world.add_geom(name="target_volume", type=mujoco.mjtGeom.mjGEOM_BOX, size=np.asarray(tv.dims) / 2,
                   pos=tv.center, quat=tv.quat_wxyz, rgba=MJ_RGBA["target"], contype=0, conaffinity=0)
    for i, b in enumerate(spec.negative_volumes):
        world.add_geom(name=f"negative_volume{i}", type=mujoco.mjtGeom.mjGEOM_BOX, size=np.asarray(b.dims) / 2,
                       pos=b.center, quat=b.quat_wxyz, rgba=MJ_RGBA["negative"], contype=0, conaffinity=0)
    world.add_light(pos=[0.6, -0.8, 2.5], dir=[-0.2, 0.3, -1.0], diffuse=[0.6, 0.6, 0.6], castshadow=True)
    ms.visual.global_.offwidth, ms.visual.global_.offheight = int(width), int(height)
    ms.visual.headlight.ambient = [0.35, 0.35, 0.35]
    ms.visual.headlight.diffuse = [0.45, 0.45, 0.45]
    model = ms.compile()
    assert model.nq == panda.DOF, model.nq
    return model


class MujocoRenderer:
    """Offscreen MuJoCo drawings of one problem: `frame(q, ghosts=..., path=...) -> (h, w, 3) uint8`."""

    def __init__(self, spec: ProblemSpec, width: int = 480, height: int = 360, camera: MjCamera | None = None):
        """Build the model and a GL context (EGL or OSMesa, see `_gl_context`)."""
        import mujoco

        self.width, self.height = int(width), int(height)
        self._ctx, self.backend = _gl_context(self.width, self.height)
        self.model = mujoco_scene_model(spec, self.width, self.height)
        self.data = mujoco.MjData(self.model)
        self._con = mujoco.MjrContext(self.model, mujoco.mjtFontScale.mjFONTSCALE_100)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._con)
        self._scn = mujoco.MjvScene(self.model, maxgeom=4000)
        self._opt = mujoco.MjvOption()
        self._pert = mujoco.MjvPerturb()
        self._cam = mujoco.MjvCamera()
        cam = camera or MjCamera()
        self._cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        self._cam.lookat[:] = cam.lookat
        self._cam.distance, self._cam.azimuth, self._cam.elevation = cam.distance, cam.azimuth, cam.elevation
        self._rect = mujoco.MjrRect(0, 0, self.width, self.height)
        self._robot_geoms = np.array([self.model.geom_bodyid[g] > 0 for g in range(self.model.ngeom)])

    def _pose(self, q) -> None:
        import mujoco

        q = np.asarray(q, np.float64)
        assert q.shape == (panda.DOF,), q.shape
        self.data.qpos[:] = q
        mujoco.mj_kinematics(self.model, self.data)

    def frame(self, q, *, ghosts=(), path: np.ndarray | None = None, path_radius: float = 0.006) -> np.ndarray:
        """The scene with the robot at q (7,), translucent copies at `ghosts` (G, 7), a polyline `path` (N, 3)."""
        import mujoco

        scn = self._scn
        self._pose(q)
        mujoco.mjv_updateScene(self.model, self.data, self._opt, None, self._cam, mujoco.mjtCatBit.mjCAT_ALL, scn)
        for g in np.asarray(ghosts, np.float64).reshape(-1, panda.DOF):
            n0 = scn.ngeom
            self._pose(g)
            mujoco.mjv_addGeoms(self.model, self.data, self._opt, self._pert, mujoco.mjtCatBit.mjCAT_DYNAMIC, scn)
            for i in range(n0, scn.ngeom):
                scn.geoms[i].rgba[3] = MJ_RGBA["ghost_alpha"]
        if path is not None:
            p = np.asarray(path, np.float64)
            assert p.ndim == 2 and p.shape[1] == 3, p.shape
            for a, b in zip(p[:-1], p[1:]):
                if scn.ngeom >= scn.maxgeom:
                    break
                g = scn.geoms[scn.ngeom]
                mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_CAPSULE, np.zeros(3), np.zeros(3), np.eye(3).ravel(),
                                    np.asarray(MJ_RGBA["path"], np.float32))
                mujoco.mjv_connector(g, mujoco.mjtGeom.mjGEOM_CAPSULE, path_radius, a, b)
                scn.ngeom += 1
        if self._ctx is None:
            raise RuntimeError("MujocoRenderer: frame() after close()")
        self._ctx.make_current()
        mujoco.mjr_render(self._rect, scn, self._con)
        rgb = np.empty((self.height, self.width, 3), np.uint8)
        mujoco.mjr_readPixels(rgb, None, self._rect, self._con)
        return np.flipud(rgb).copy()  # GL rows run bottom-up

    def segment(self, q) -> np.ndarray:
        """(h, w) int: id of the model geom seen at each pixel with the robot at q (7,), -1 for none."""
        import mujoco

        scn = self._scn
        self._pose(q)
        mujoco.mjv_updateScene(self.model, self.data, self._opt, None, self._cam, mujoco.mjtCatBit.mjCAT_ALL, scn)
        scn.flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = 1
        scn.flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = 1
        try:
            if self._ctx is None:
                raise RuntimeError("MujocoRenderer: segment() after close()")
            self._ctx.make_current()
            mujoco.mjr_render(self._rect, scn, self._con)
            rgb = np.empty((self.height, self.width, 3), np.uint8)
            mujoco.mjr_readPixels(rgb, None, self._rect, self._con)
        finally:
            scn.flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = 0
            scn.flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = 0
        seg = np.flipud(rgb).astype(np.int64)
        seg = seg[..., 0] + seg[..., 1] * 256 + seg[..., 2] * 65536  # segid + 1; 0 = background
        lut = np.full(scn.ngeom + 2, -1, np.int64)
        for i in range(scn.ngeom):
            g = scn.geoms[i]
            if g.segid >= 0 and g.objtype == mujoco.mjtObj.mjOBJ_GEOM:
                lut[g.segid + 1] = g.objid
        return lut[np.clip(seg, 0, lut.size - 1)]

    def project(self, points: np.ndarray) -> np.ndarray:
        """World points (N, 3) -> (N, 2) pixel (column, row) of the last frame's camera."""
        import mujoco

        # Mono rendering looks from the average of the two stereo eyes (ipd apart).
        cam = mujoco.mjv_averageCamera(self._scn.camera[0], self._scn.camera[1])
        pos, fwd, up = (np.asarray(cam.pos, np.float64), np.asarray(cam.forward, np.float64),
                        np.asarray(cam.up, np.float64))
        right = np.cross(fwd, up)
        v = np.asarray(points, np.float64) - pos
        x, y, z = v @ right, v @ up, v @ fwd
        near, top, bottom = float(cam.frustum_near), float(cam.frustum_top), float(cam.frustum_bottom)
        # mjr_render widens the frustum to the viewport's aspect ratio around frustum_center.
        half_w = (top - bottom) / 2 * self.width / self.height
        cx = float(cam.frustum_center)
        u = ((x * near / z - cx) / half_w + 1) / 2 * self.width
        r = (1 - ((y * near / z) - (top + bottom) / 2) / ((top - bottom) / 2)) / 2 * self.height
        return np.stack([u, r], -1)

    def close(self) -> None:
        """Free the GL resources."""
        self._con.free()
        # Drop the context rather than free() it: its __del__ frees it (once), now, while the GL
        # modules are alive; an explicit free() would be repeated by __del__ at interpreter exit.
        self._ctx = None


def resample(trajectory: np.ndarray, n: int) -> np.ndarray:
    """(H, 7) -> (n, 7) joint-space waypoints evenly spaced in time (linear interpolation)."""
    w = np.asarray(trajectory, np.float64)
    assert w.ndim == 2 and w.shape[1] == panda.DOF, w.shape
    s = np.linspace(0, w.shape[0] - 1, n)
    i = np.minimum(np.floor(s).astype(int), w.shape[0] - 2) if w.shape[0] > 1 else np.zeros(n, int)
    f = (s - i)[:, None] if w.shape[0] > 1 else np.zeros((n, 1))
    return w[i] * (1 - f) + w[np.minimum(i + 1, w.shape[0] - 1)] * f


def gripper_path(trajectory: np.ndarray) -> np.ndarray:
    """(H, 7) -> (H, 3) right_gripper positions (numpy FK)."""
    return io.forward_kinematics_np(np.asarray(trajectory, np.float64))[:, panda.FRAME_INDEX["right_gripper"], :3, 3]


def render_plan_png(spec: ProblemSpec, out_path, trajectory: np.ndarray | None = None, *, ghosts: int = 4,
                    width: int = 640, height: int = 480, camera: MjCamera | None = None) -> pathlib.Path:
    """MuJoCo still: robot at the goal end of the trajectory, `ghosts` translucent poses before, gripper path."""
    from PIL import Image

    w = np.asarray(spec.start, np.float64)[None] if trajectory is None else np.asarray(trajectory, np.float64)
    r = MujocoRenderer(spec, width, height, camera)
    try:
        g = resample(w, ghosts + 2)[:-1] if (w.shape[0] > 1 and ghosts > 0) else np.zeros((0, 7))
        img = r.frame(w[-1], ghosts=g, path=gripper_path(w) if w.shape[0] > 1 else None)
    finally:
        r.close()
    out_path = pathlib.Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    io.atomic_write(out_path, lambda f: Image.fromarray(img).save(f, format="PNG"), mode="wb")
    return out_path


def render_plan_frames(spec: ProblemSpec, trajectory: np.ndarray | None, frames: int, *, width: int = 480,
                       height: int = 360, camera: MjCamera | None = None, progress=None) -> np.ndarray:
    """(frames, h, w, 3) uint8: the robot playing the trajectory, gripper path drawn, via MuJoCo.

    `progress`, if given, wraps the iterable of configurations (e.g. a tqdm bar).
    """
    w = np.asarray(spec.start, np.float64)[None] if trajectory is None else np.asarray(trajectory, np.float64)
    qs = resample(w, frames)
    path = gripper_path(w) if w.shape[0] > 1 else None
    r = MujocoRenderer(spec, width, height, camera)
    try:
        it = qs if progress is None else progress(qs)
        return np.stack([r.frame(q, path=path) for q in it])
    finally:
        r.close()


def save_animation(images: np.ndarray, out_path, fps: float = 10.0) -> pathlib.Path:
    """Write (N, h, w, 3) uint8 frames as an animated GIF (looping)."""
    from PIL import Image

    out_path = pathlib.Path(out_path)
    if out_path.suffix.lower() != ".gif":
        raise ValueError(f"{out_path}: only .gif animations are written")
    out_path.parent.mkdir(parents=True, exist_ok=True)
    # One shared adaptive palette: small files and no per-frame colour flicker.
    first = Image.fromarray(images[0]).quantize(colors=128, method=Image.Quantize.MEDIANCUT)
    frames = [Image.fromarray(im).quantize(palette=first, dither=Image.Dither.NONE) for im in images]
    io.atomic_write(out_path, lambda f: frames[0].save(f, format="GIF", save_all=True, append_images=frames[1:],
                                                       duration=round(1000 / fps), loop=0, optimize=True, disposal=1),
                    mode="wb")
    return out_path
