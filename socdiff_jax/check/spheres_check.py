"""Fast conservative validity checking with the Panda sphere model (numba, CPU).

Used as the OMPL state validity checker of the expert data generator: one call per
configuration from Python, so everything (FK, sphere-vs-obstacle, sphere-vs-sphere) is
one numba function over a few flat arrays. Conservative: a sphere covers its link's
collision hull (`socdiff_jax.robot.spheres`), and sphere-vs-box / sphere-vs-cylinder
distances are exact, so a configuration the mesh check finds in environment collision
is (up to the fitted margin) always reported in collision here.
"""
from __future__ import annotations

import functools

import numba
import numpy as np

from socdiff_jax.robot import panda
from socdiff_jax.robot import spheres as spheres_mod

#: A candidate self pair is dropped when it overlaps in more than this fraction of the
#: mesh-self-collision-free random configurations (spheres that merely overlap near a
#: joint) ...
PRUNE_OVERLAP_FRACTION = 0.05
#: ... measured on this many random in-limit configurations.
PRUNE_SAMPLES = 4000


def _fk_tables():
    from socdiff_jax.robot import kinematics

    robot = kinematics.load_robot()
    return (np.asarray(robot.T_parent_origin, np.float64), np.asarray(robot.axis, np.float64),
            np.asarray(robot.joint_index, np.int64), np.asarray(robot.parent, np.int64))


@numba.njit(cache=True)
def frames_into(q, Tpo, axis, jidx, parent, out):
    """All frames' world transforms (F, 4, 4) into `out` (allocation-free: hot path)."""
    frames_tail(q, Tpo, axis, jidx, parent, out, 0)


@numba.njit(cache=True)
def frames_tail(q, Tpo, axis, jidx, parent, out, f0):
    """`frames_into` from frame f0 on, frames < f0 already in `out` (parents come before their children)."""
    T = np.empty((4, 4))
    R = np.empty((3, 3))
    for f in range(f0, Tpo.shape[0]):
        j = jidx[f]
        if j >= 0:
            x, y, z = axis[f, 0], axis[f, 1], axis[f, 2]
            c, s = np.cos(q[j]), np.sin(q[j])
            C = 1.0 - c
            R[0, 0] = c + x * x * C
            R[0, 1] = x * y * C - z * s
            R[0, 2] = x * z * C + y * s
            R[1, 0] = y * x * C + z * s
            R[1, 1] = c + y * y * C
            R[1, 2] = y * z * C - x * s
            R[2, 0] = z * x * C - y * s
            R[2, 1] = z * y * C + x * s
            R[2, 2] = c + z * z * C
            for a in range(4):
                for b in range(3):
                    T[a, b] = Tpo[f, a, 0] * R[0, b] + Tpo[f, a, 1] * R[1, b] + Tpo[f, a, 2] * R[2, b]
                T[a, 3] = Tpo[f, a, 3]
        else:
            for a in range(4):
                for b in range(4):
                    T[a, b] = Tpo[f, a, b]
        p = parent[f]
        if p < 0:
            for a in range(4):
                for b in range(4):
                    out[f, a, b] = T[a, b]
        else:
            for a in range(3):
                for b in range(4):
                    out[f, a, b] = (out[p, a, 0] * T[0, b] + out[p, a, 1] * T[1, b]
                                    + out[p, a, 2] * T[2, b] + out[p, a, 3] * T[3, b])
            out[f, 3, 0] = 0.0
            out[f, 3, 1] = 0.0
            out[f, 3, 2] = 0.0
            out[f, 3, 3] = 1.0


@numba.njit(cache=True)
def place_spheres(frames, sframe, scenter, world):
    """World centres (S, 3) of sphere centres scenter (S, 3) given in their frames sframe (S,) (frames from frames_into)."""
    for s in range(sframe.shape[0]):
        f = sframe[s]
        for a in range(3):
            world[s, a] = (frames[f, a, 0] * scenter[s, 0] + frames[f, a, 1] * scenter[s, 1]
                           + frames[f, a, 2] * scenter[s, 2] + frames[f, a, 3])


@numba.njit(cache=True)
def _sphere_world(q, Tpo, axis, jidx, parent, sframe, scenter, lframe, lcenter, frames, world, lworld):
    """World centres of every sphere (S, 3) and every link's bounding sphere (L, 3)."""
    frames_into(q, Tpo, axis, jidx, parent, frames)
    place_spheres(frames, sframe, scenter, world)
    place_spheres(frames, lframe, lcenter, lworld)


@numba.njit(cache=True)
def cuboid_excess(px, py, pz, cub, b):
    """Point against cuboid b of a `obstacle_tables` table: (squared distance outside, largest axis
    excess |local| - half; negative on every axis means inside)."""
    dx, dy, dz = px - cub[b, 0], py - cub[b, 1], pz - cub[b, 2]
    out2, inside = 0.0, -1e9
    for a in range(3):  # local = R^T d
        loc = cub[b, 3 + a] * dx + cub[b, 6 + a] * dy + cub[b, 9 + a] * dz
        e = abs(loc) - cub[b, 12 + a]
        if e > 0.0:
            out2 += e * e
        inside = max(inside, e)
    return out2, inside


@numba.njit(cache=True)
def cylinder_excess(px, py, pz, cyl, b):
    """Point against cylinder b of a `obstacle_tables` table: (radial excess, axial excess), each
    negative inside."""
    dx, dy, dz = px - cyl[b, 0], py - cyl[b, 1], pz - cyl[b, 2]
    lx = cyl[b, 3] * dx + cyl[b, 6] * dy + cyl[b, 9] * dz
    ly = cyl[b, 4] * dx + cyl[b, 7] * dy + cyl[b, 10] * dz
    lz = cyl[b, 5] * dx + cyl[b, 8] * dy + cyl[b, 11] * dz
    return np.sqrt(lx * lx + ly * ly) - cyl[b, 12], abs(lz) - cyl[b, 13]


@numba.njit(cache=True)
def _sphere_in_cuboid(px, py, pz, r, cub, b):
    return cuboid_excess(px, py, pz, cub, b)[0] < r * r


@numba.njit(cache=True)
def _sphere_in_cylinder(px, py, pz, r, cyl, b):
    er, ez = cylinder_excess(px, py, pz, cyl, b)
    acc = 0.0
    if er > 0.0:
        acc += er * er
    if ez > 0.0:
        acc += ez * ez
    return acc < r * r


@numba.njit(cache=True)
def _near(x, c, k, y, b, lim):
    dx, dy, dz = x[k, 0] - c[b, 0], x[k, 1] - c[b, 1], x[k, 2] - c[b, 2]
    return dx * dx + dy * dy + dz * dz <= lim * lim


@numba.njit(cache=True)
def _env_hit(world, srad, lworld, lrad, lstart, lenv, cub, cyl):
    """Any env sphere penetrating an obstacle? Link bounding spheres prune first.

    cub (B, 16): centre 3, R row-major 9, half sides 3, bounding radius 1;
    cyl (Y, 15): centre 3, R 9, radius, half-height, bounding radius.
    """
    for k in range(lrad.shape[0]):
        if not lenv[k]:
            continue
        for b in range(cub.shape[0]):
            if not _near(lworld, cub, k, 0, b, lrad[k] + cub[b, 15]):
                continue
            for s in range(lstart[k], lstart[k + 1]):
                if _near(world, cub, s, 0, b, srad[s] + cub[b, 15]) and _sphere_in_cuboid(
                        world[s, 0], world[s, 1], world[s, 2], srad[s], cub, b):
                    return True
        for b in range(cyl.shape[0]):
            if not _near(lworld, cyl, k, 0, b, lrad[k] + cyl[b, 14]):
                continue
            for s in range(lstart[k], lstart[k + 1]):
                if _near(world, cyl, s, 0, b, srad[s] + cyl[b, 14]) and _sphere_in_cylinder(
                        world[s, 0], world[s, 1], world[s, 2], srad[s], cyl, b):
                    return True
    return False


@numba.njit(cache=True)
def _self_hit(world, srad, lworld, lrad, lpairs, lpstart, pairs):
    """Any allowed sphere pair overlapping? Pairs are grouped by link pair, pruned by link bounds."""
    for p in range(lpairs.shape[0]):
        a, b = lpairs[p, 0], lpairs[p, 1]
        if not _near(lworld, lworld, a, 0, b, lrad[a] + lrad[b]):
            continue
        for k in range(lpstart[p], lpstart[p + 1]):
            i, j = pairs[k, 0], pairs[k, 1]
            dx, dy, dz = world[i, 0] - world[j, 0], world[i, 1] - world[j, 1], world[i, 2] - world[j, 2]
            rr = srad[i] + srad[j]
            if dx * dx + dy * dy + dz * dz < rr * rr:
                return True
    return False


@numba.njit(cache=True)
def _in_limits(q, lo, hi):
    for j in range(q.shape[0]):
        if q[j] < lo[j] or q[j] > hi[j]:
            return False
    return True


@numba.njit(cache=True)
def _valid(q, fi, ff):
    """One configuration: the int tables `fi` and float tables `ff` are tuples (few dispatch args)."""
    Tpo, axis, scenter, srad, lcenter, lrad, cub, cyl, lo, hi, frames, world, lworld = ff
    jidx, parent, sframe, lframe, lstart, lenv, lpairs, lpstart, pairs = fi
    if not _in_limits(q, lo, hi):
        return False
    _sphere_world(q, Tpo, axis, jidx, parent, sframe, scenter, lframe, lcenter, frames, world, lworld)
    if _env_hit(world, srad, lworld, lrad, lstart, lenv, cub, cyl):
        return False
    return not _self_hit(world, srad, lworld, lrad, lpairs, lpstart, pairs)


@numba.njit(cache=True)
def _valid_batch(qs, fi, ff, out_env, out_self, out_lim):
    Tpo, axis, scenter, srad, lcenter, lrad, cub, cyl, lo, hi, frames, world, lworld = ff
    jidx, parent, sframe, lframe, lstart, lenv, lpairs, lpstart, pairs = fi
    for n in range(qs.shape[0]):
        q = qs[n]
        out_lim[n] = _in_limits(q, lo, hi)
        _sphere_world(q, Tpo, axis, jidx, parent, sframe, scenter, lframe, lcenter, frames, world, lworld)
        out_env[n] = not _env_hit(world, srad, lworld, lrad, lstart, lenv, cub, cyl)
        out_self[n] = not _self_hit(world, srad, lworld, lrad, lpairs, lpstart, pairs)


@numba.njit(cache=True)
def _motion_valid(q0, q1, max_step, fi, ff):
    dmax = 0.0
    for j in range(q0.shape[0]):
        dmax = max(dmax, abs(q1[j] - q0[j]))
    n = max(1, int(np.ceil(dmax / max_step)))
    q = np.empty_like(q0)
    for i in range(1, n + 1):  # q0 is assumed checked already (OMPL's contract)
        s = i / n
        for j in range(q0.shape[0]):
            q[j] = q0[j] + s * (q1[j] - q0[j])
        if not _valid(q, fi, ff):
            return False
    return True


@numba.njit(cache=True)
def _pair_overlaps(qs, Tpo, axis, jidx, parent, sframe, scenter, srad, pairs, frames, world, out):
    lframe = np.zeros(0, np.int64)
    lcenter = np.zeros((0, 3))
    lworld = np.zeros((0, 3))
    for n in range(qs.shape[0]):
        _sphere_world(qs[n], Tpo, axis, jidx, parent, sframe, scenter, lframe, lcenter, frames, world, lworld)
        for k in range(pairs.shape[0]):
            i, j = pairs[k, 0], pairs[k, 1]
            dx, dy, dz = world[i, 0] - world[j, 0], world[i, 1] - world[j, 1], world[i, 2] - world[j, 2]
            rr = srad[i] + srad[j]
            out[n, k] = dx * dx + dy * dy + dz * dz < rr * rr


def obstacle_tables(scene, rotmat=None) -> tuple[np.ndarray, np.ndarray]:
    """Scene -> flat cuboid (B, 16) and cylinder (Y, 15) tables for the numba kernels.

    rotmat: quaternion wxyz (4,) -> rotation (3, 3); default `transforms.quat_to_rotmat`.
    """
    from socdiff_jax.check.mujoco_model import obstacle_arrays

    if rotmat is None:
        from socdiff_jax import transforms

        rotmat = transforms.quat_to_rotmat
    obs = obstacle_arrays(scene)
    cub = np.zeros((len(obs["cuboids"]), 16))
    for i, (c, d, q) in enumerate(obs["cuboids"]):
        cub[i, :3], cub[i, 3:12], cub[i, 12:15] = c, np.asarray(rotmat(q)).reshape(-1), d / 2
        cub[i, 15] = np.linalg.norm(d / 2)
    cyl = np.zeros((len(obs["cylinders"]), 15))
    for i, (c, r, h, q) in enumerate(obs["cylinders"]):
        cyl[i, :3], cyl[i, 3:12], cyl[i, 12], cyl[i, 13] = c, np.asarray(rotmat(q)).reshape(-1), r, h / 2
        cyl[i, 14] = np.hypot(r, h / 2)
    return cub, cyl


class _Kernel:
    """Flat tables shared by every numba call (spheres sorted by link, pairs by link pair)."""

    def __init__(self, model: spheres_mod.SphereModel, scene=None):
        self.fk = _fk_tables()
        frame = np.asarray(model.frame, np.int64)
        order = np.argsort(frame, kind="stable")
        inv = np.empty_like(order)
        inv[order] = np.arange(len(order))
        self.sframe = frame[order]
        self.scenter = np.ascontiguousarray(np.asarray(model.center, np.float64)[order])
        self.srad = np.ascontiguousarray(np.asarray(model.radius, np.float64)[order])
        senv = np.asarray(model.env, np.bool_)[order]
        self.lframe, lstart = np.unique(self.sframe, return_index=True)
        self.lstart = np.append(lstart, len(self.sframe)).astype(np.int64)
        L = len(self.lframe)
        self.lenv = np.array([senv[self.lstart[k]] for k in range(L)], np.bool_)
        self.lcenter, self.lrad = np.zeros((L, 3)), np.zeros(L)
        for k in range(L):  # bounding sphere of the link's spheres: centroid + farthest reach
            sl = slice(self.lstart[k], self.lstart[k + 1])
            c = self.scenter[sl].mean(axis=0)
            self.lcenter[k] = c
            self.lrad[k] = np.max(np.linalg.norm(self.scenter[sl] - c, axis=1) + self.srad[sl])
        link_of = np.searchsorted(self.lframe, self.sframe)
        pairs = inv[np.asarray(model.self_pairs, np.int64).reshape(-1, 2)]
        pairs = np.sort(pairs, axis=1)
        lp = np.sort(link_of[pairs], axis=1)
        key = lp[:, 0] * L + lp[:, 1]
        o = np.argsort(key, kind="stable")
        self.pairs, key = np.ascontiguousarray(pairs[o]), key[o]
        ukey, pstart = np.unique(key, return_index=True)
        self.lpairs = np.stack([ukey // L, ukey % L], axis=1).astype(np.int64).reshape(-1, 2)
        self.lpstart = np.append(pstart, len(key)).astype(np.int64)
        self.cub, self.cyl = obstacle_tables(scene)
        self.lo = panda.JOINT_LIMITS[:, 0] - panda.JOINT_LIMIT_TOLERANCE
        self.hi = panda.JOINT_LIMITS[:, 1] + panda.JOINT_LIMIT_TOLERANCE
        self.frames = np.zeros((len(panda.FRAME_NAMES), 4, 4))
        self.world = np.zeros((len(self.sframe), 3))
        self.lworld = np.zeros((L, 3))
        Tpo, axis, jidx, parent = self.fk
        self.ff = (Tpo, axis, self.scenter, self.srad, self.lcenter, self.lrad, self.cub, self.cyl, self.lo,
                   self.hi, self.frames, self.world, self.lworld)
        self.fi = (jidx, parent, self.sframe, self.lframe, self.lstart, self.lenv.astype(np.int64), self.lpairs,
                   self.lpstart, self.pairs)


@functools.lru_cache(maxsize=1)
def pruned_self_pairs() -> tuple:
    """Safe self-collision sphere pairs: candidates minus those overlapping in more than
    PRUNE_OVERLAP_FRACTION of mesh-self-free random configurations (deterministic seed;
    cached on disk beside the sphere fit)."""
    fit_path = spheres_mod._cache_path()
    path = fit_path.with_name(fit_path.stem + f"_pairs_{PRUNE_OVERLAP_FRACTION:g}_{PRUNE_SAMPLES}.npy")
    try:
        return tuple(tuple(int(v) for v in p) for p in np.load(path))
    except (OSError, ValueError):
        pass
    pairs = _prune()
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".{np.random.randint(1 << 30)}.tmp.npy")
        np.save(tmp, np.asarray(pairs, np.int64).reshape(-1, 2))
        tmp.replace(path)
    except OSError:
        pass
    return pairs


def _prune() -> tuple:
    from socdiff_jax.check.mesh import MeshChecker

    full = spheres_mod.panda_spheres(self_pairs=spheres_mod.candidate_self_pairs(spheres_mod._fitted()[2]))
    rng = np.random.default_rng(12345)
    qs = rng.uniform(panda.JOINT_LIMITS[:, 0], panda.JOINT_LIMITS[:, 1], size=(PRUNE_SAMPLES, panda.DOF))
    self_free = MeshChecker(None).config_report(qs)["self_free"]
    pairs = np.asarray(full.self_pairs, np.int64)
    over = np.zeros((len(qs), len(pairs)), np.bool_)
    fk = _fk_tables()
    _pair_overlaps(qs, *fk, np.asarray(full.frame, np.int64), np.asarray(full.center, np.float64),
                   np.asarray(full.radius, np.float64), pairs, np.zeros((len(panda.FRAME_NAMES), 4, 4)),
                   np.zeros((full.num_spheres, 3)), over)
    rate = over[self_free].mean(axis=0)
    keep = rate <= PRUNE_OVERLAP_FRACTION
    return tuple(tuple(int(v) for v in p) for p in pairs[keep])


class SphereChecker:
    """Conservative sphere-model validity checker for one scene (None: self-collision only).

    Not thread-safe (scratch buffers); one per thread.
    """

    def __init__(self, scene=None, spheres: spheres_mod.SphereModel | None = None):
        self.spheres = spheres if spheres is not None else spheres_mod.panda_spheres()
        self._k = _Kernel(self.spheres, scene)
        self._fi, self._ff = self._k.fi, self._k.ff
        self.config_valid(panda.NEUTRAL)  # compile (or load the numba cache) now, not in the planner

    def config_valid(self, q) -> bool:
        """One configuration (7,) -> valid (in limits, env-free, self-free)."""
        q = np.asarray(q, dtype=np.float64)
        return bool(_valid(q, self._fi, self._ff))

    def config_report(self, qs) -> dict:
        """(N, 7) -> dict of (N,) bool env_free, self_free, within_limits."""
        qs = np.ascontiguousarray(np.atleast_2d(np.asarray(qs, dtype=np.float64)))
        assert qs.ndim == 2 and qs.shape[1] == panda.DOF, qs.shape
        n = len(qs)
        env, slf, lim = np.zeros(n, np.bool_), np.zeros(n, np.bool_), np.zeros(n, np.bool_)
        _valid_batch(qs, self._fi, self._ff, env, slf, lim)
        return {"env_free": env, "self_free": slf, "within_limits": lim}

    def configs_valid(self, qs) -> np.ndarray:
        """(N, 7) -> (N,) bool valid."""
        r = self.config_report(qs)
        return r["env_free"] & r["self_free"] & r["within_limits"]

    def motion_valid(self, q0, q1, max_step_rad: float = 0.05) -> bool:
        """Is the straight joint-space segment q0 -> q1 valid at steps <= max_step_rad? (q0 not re-checked)."""
        q0 = np.asarray(q0, dtype=np.float64)
        q1 = np.asarray(q1, dtype=np.float64)
        return bool(_motion_valid(q0, q1, float(max_step_rad), self._fi, self._ff))
