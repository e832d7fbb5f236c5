"""Sharded, resumable expert-trajectory generation into HDF5 files in M-pi-nets' layout.

A run of N problems is cut into shards of fixed problem indices; problem i's scene type,
problem type, random stream and OMPL seed depend only on (seed, i), so a shard's content
does not depend on which worker ran it or on whether the run was interrupted. A shard is
written to `tmp` then `os.replace`d, so a killed run loses only the shards in flight.

Workers import OMPL, numba and MuJoCo; JAX only if a problem source needs it (IK), and
then on the CPU with one thread (set here before any import).
"""
from __future__ import annotations

import dataclasses
import json
import os
import pathlib
import time
from typing import Sequence

import numpy as np

from socdiff_jax.data.global_expert import STATUSES, GlobalExpertConfig

SCENE_TYPES = ("tabletop", "cubby", "merged_cubby", "dresser")
PROBLEM_TYPES = ("task_oriented", "neutral_start", "neutral_goal")
#: M-pi-nets' scene mix (600 / 300 / 300 / 600 of 1800).
SCENE_WEIGHTS = {"tabletop": 2.0, "cubby": 1.0, "merged_cubby": 1.0, "dresser": 2.0}
MAX_CUBOIDS = 40
MAX_CYLINDERS = 40
MAX_NEGATIVE_VOLUMES = 8
HORIZON = 50
SHARD_FORMAT = "socdiff.expert_shard/1"


#: The hybrid experts `GenerationConfig.hybrid_expert` names, as the data card describes them.
_HYBRID_EXPERT_TEXT = {
    "simple": "simplified (straight end-effector path + DLS IK)",
    "planned": "planned (OMPL AORRTC plan for the floating gripper + DLS IK with obstacle repulsion)",
}
HYBRID_EXPERTS = tuple(_HYBRID_EXPERT_TEXT)


@dataclasses.dataclass(frozen=True)
class GenerationConfig:
    """One generation run.

    Attributes:
      scenes: scene types to draw from (M-pi-nets' weights among them), or ("toy",).
      n: number of problems attempted (solved ones are stored).
      seed: run seed; problem i is a pure function of (seed, i).
      shard_size: problems per shard file.
      expert: global expert settings.
      mesh_resolution_rad: resolution of the final mesh check between waypoints.
      hybrid: also run the hybrid expert (`hybrid_expert`) on every problem.
      per_scene: 0 draws one scene per problem; M > 0 draws M problems (all three types) per
        scene through the batch path `scene.generate.generate_problems_per_scene` (about 14 to
        25 times faster problem generation; problem i is number i % M of scene slot i // M).
      hybrid_expert: "simple" (`hybrid_expert.plan_hybrid`: straight gripper path + DLS IK, what
        the v1 test sets were built with) or "planned" (`hybrid_planned.plan_hybrid_planned`: an
        OMPL plan for the floating gripper followed with obstacle repulsion; 85 of 96 problems
        against 44 of 96, experiments/results/data/hybrid_expert_compare.md).
    """

    scenes: tuple = ("tabletop", "cubby", "merged_cubby", "dresser")
    n: int = 100
    seed: int = 0
    shard_size: int = 25
    expert: GlobalExpertConfig = GlobalExpertConfig()
    mesh_resolution_rad: float = 0.05
    hybrid: bool = True
    per_scene: int = 0
    hybrid_expert: str = "simple"

    def __post_init__(self):
        if self.hybrid_expert not in HYBRID_EXPERTS:
            raise ValueError(f"hybrid_expert must be one of {HYBRID_EXPERTS}, got {self.hybrid_expert!r}")

    def to_json(self) -> dict:
        d = dataclasses.asdict(self)
        d["scenes"] = list(self.scenes)
        if d["hybrid_expert"] == "simple":  # runs made before the option existed resume unchanged
            del d["hybrid_expert"]
        return d

    @staticmethod
    def from_json(d: dict) -> "GenerationConfig":
        d = dict(d)
        d["scenes"] = tuple(d["scenes"])
        d["expert"] = GlobalExpertConfig(**d["expert"])
        d.setdefault("per_scene", 0)
        return GenerationConfig(**d)


def problem_assignment(cfg: GenerationConfig, i: int) -> tuple[str, str, np.random.Generator]:
    """Scene type, problem type and random generator of problem i (a pure function of seed, i)."""
    rng = np.random.default_rng([cfg.seed, i])
    w = np.array([SCENE_WEIGHTS.get(s, 1.0) for s in cfg.scenes])
    scene = cfg.scenes[int(rng.choice(len(w), p=w / w.sum()))]
    ptype = PROBLEM_TYPES[int(rng.integers(len(PROBLEM_TYPES)))]
    return scene, ptype, rng


def slot_scene_type(cfg: GenerationConfig, j: int) -> str:
    """Scene type of scene slot j in a per-scene run (M-pi-nets' mix; pure function of seed, j)."""
    rng = np.random.default_rng([cfg.seed, j, 7])
    w = np.array([SCENE_WEIGHTS.get(s, 1.0) for s in cfg.scenes])
    return cfg.scenes[int(rng.choice(len(w), p=w / w.sum()))]


def problem_seed(cfg: GenerationConfig, i: int) -> int:
    """OMPL seed of problem i."""
    return int(np.random.default_rng([cfg.seed, i, 1]).integers(1, 2**31 - 2))


def shard_ranges(n: int, shard_size: int) -> list[tuple[int, int]]:
    """[(first index, end index)] of every shard."""
    return [(a, min(n, a + shard_size)) for a in range(0, n, shard_size)]


def shard_path(out: pathlib.Path, k: int) -> pathlib.Path:
    return out / "shards" / f"shard_{k:05d}.h5"


# ------------------------------------------------------------------ problem sources


def _pad(a: np.ndarray, n: int, width: int, fill: np.ndarray | float = 0.0) -> np.ndarray:
    out = np.empty((n, width), dtype=np.float32)
    out[:] = fill
    out[: len(a)] = np.asarray(a, dtype=np.float32).reshape(len(a), width)
    return out


def _empty_obstacles() -> dict:
    return {
        "cuboid_centers": np.zeros((0, 3)), "cuboid_dims": np.zeros((0, 3)), "cuboid_quats": np.zeros((0, 4)),
        "cylinder_centers": np.zeros((0, 3)), "cylinder_radii": np.zeros((0,)),
        "cylinder_heights": np.zeros((0,)), "cylinder_quats": np.zeros((0, 4)),
    }


class _ToyProblem:
    """Forbidden balls in joint space (tests): start, goals and a validity function."""

    def __init__(self, rng: np.random.Generator):
        from socdiff_jax.robot import panda

        lo, hi = panda.JOINT_LIMITS[:, 0] + 0.05, panda.JOINT_LIMITS[:, 1] - 0.05
        self.centers = rng.uniform(lo, hi, size=(8, 7))
        self.radius = 1.4
        qs = rng.uniform(lo, hi, size=(200, 7))
        free = qs[[self.is_valid(q) for q in qs]]
        self.start, self.goals = free[0], free[1:2]
        self.obstacles = _empty_obstacles()
        from socdiff_jax.scene.io import right_gripper_pose

        self.goal_position, self.goal_quat = right_gripper_pose(self.goals[0])

    def is_valid(self, q: np.ndarray) -> bool:
        return bool(np.all(np.sum((self.centers - q) ** 2, axis=1) > self.radius**2))

    def accept(self, waypoints: np.ndarray) -> bool:
        from socdiff_jax.data.smoothing import motion_valid_from, path_valid

        return path_valid(waypoints, motion_valid_from(self.is_valid), 0.02)


class _NumpyScene:
    """Duck-typed `Scene` of numpy arrays (no JAX in workers)."""

    def __init__(self, ob: dict):
        self.cuboid_center, self.cuboid_dims, self.cuboid_quat = ob["cuboid_centers"], ob["cuboid_dims"], ob["cuboid_quats"]
        self.cuboid_mask = np.ones(len(ob["cuboid_centers"]), bool)
        self.cylinder_center, self.cylinder_radius = ob["cylinder_centers"], ob["cylinder_radii"]
        self.cylinder_height, self.cylinder_quat = ob["cylinder_heights"], ob["cylinder_quats"]
        self.cylinder_mask = np.ones(len(ob["cylinder_centers"]), bool)


class _ScenePy:
    """An M-pi-nets-style problem from `socdiff_jax.scene.generate` with our checkers."""

    def __init__(self, spec, mesh_resolution: float, checkers=None):
        from socdiff_jax import check
        from socdiff_jax.scene import io

        self.spec = spec
        self.obstacles = io.filtered_obstacles(self.spec)
        if checkers is None:  # problems of one scene share them (a MeshChecker costs ~0.1 s to build)
            scene = _NumpyScene(self.obstacles)
            checkers = (check.MeshChecker(scene), check.SphereChecker(scene))
        self.mesh, self.sphere = checkers
        self.start = np.asarray(self.spec.start, dtype=np.float64)
        goal_q = self.spec.goal_q
        self.goals = None if goal_q is None else np.atleast_2d(np.asarray(goal_q, dtype=np.float64))
        self.goal_position = np.asarray(self.spec.goal_position)
        self.goal_quat = np.asarray(self.spec.goal_quat_wxyz)
        self.mesh_resolution = mesh_resolution
        self.counts = {"sphere": 0, "mesh": 0}

    def is_valid(self, q: np.ndarray) -> bool:
        # The sphere model is conservative (never calls a colliding configuration free) and
        # fast; configurations it rejects are decided by the meshes, as M-pi-nets' expert
        # does, so that goals close to surfaces stay reachable.
        self.counts["sphere"] += 1
        if self.sphere.config_valid(q):
            return True
        self.counts["mesh"] += 1
        return self.mesh.config_valid(q)

    def motion_valid(self, q0: np.ndarray, q1: np.ndarray, max_step: float) -> bool:
        # One numba call for the whole segment; only a rejected segment is re-checked point by point.
        if self.sphere.motion_valid(q0, q1, max_step):
            return True
        n = max(1, int(np.ceil(np.max(np.abs(q1 - q0)) / max_step)))
        return all(self.is_valid(q0 + s * (q1 - q0)) for s in np.linspace(0.0, 1.0, n + 1)[1:])

    def shortcut_valid(self, q0: np.ndarray, q1: np.ndarray, max_step: float) -> bool:
        # Shortcuts are optional: the conservative sphere verdict alone is enough (measured: the
        # mesh fallback made shortcutting cost more than planning in cubbies).
        return self.sphere.motion_valid(q0, q1, max_step)

    def accept(self, waypoints: np.ndarray) -> bool:
        return self.mesh.check_trajectory(waypoints, resolution_rad=self.mesh_resolution, stop_at_first=True).valid


def make_problem(cfg: GenerationConfig, i: int):
    """Problem i of a run: an object with start, goals, is_valid, accept, obstacles."""
    if cfg.per_scene > 0 and cfg.scenes != ("toy",):
        return _SlotCache(cfg).problem(i)
    scene, ptype, rng = problem_assignment(cfg, i)
    if scene == "toy":
        return scene, ptype, rng, _ToyProblem(rng)
    from socdiff_jax.scene import generate as scene_generate

    spec = scene_generate.generate_problem(scene, ptype, rng)
    return scene, ptype, rng, _ScenePy(spec, cfg.mesh_resolution_rad)


def obstacles_key(ob: dict) -> bytes:
    """Bytes identifying an obstacle dict (`io.filtered_obstacles` keys): one checker pair per key."""
    return b"".join(np.ascontiguousarray(ob[k], np.float64).tobytes() for k in sorted(ob))


class _SlotCache:
    """Per-scene runs: the problems of the last scene slot and one pair of checkers per scene.

    A slot is filled from several scenes when the first cannot serve all its problems, so the
    checkers are keyed by the problem's own obstacles, never shared across scenes.
    """

    def __init__(self, cfg: GenerationConfig):
        self.cfg, self.slot, self.specs, self.checkers = cfg, None, None, {}

    def checkers_for(self, spec):
        from socdiff_jax import check
        from socdiff_jax.scene import io

        ob = io.filtered_obstacles(spec)
        key = obstacles_key(ob)
        if key not in self.checkers:
            sc = _NumpyScene(ob)
            self.checkers[key] = (check.MeshChecker(sc), check.SphereChecker(sc))
        return self.checkers[key]

    def problem(self, i: int):
        from socdiff_jax.scene import generate as scene_generate

        m = self.cfg.per_scene
        j = i // m
        scene = slot_scene_type(self.cfg, j)
        if self.slot != j:
            self.specs = scene_generate.generate_problems_per_scene(scene, m, self.cfg.seed, m, start_index=j * m)
            self.checkers, self.slot = {}, j
        spec = self.specs[i % m]
        rng = np.random.default_rng([self.cfg.seed, i, 2])
        return scene, spec.problem_type, rng, _ScenePy(spec, self.cfg.mesh_resolution_rad, self.checkers_for(spec))


# ------------------------------------------------------------------ one shard


def _worker_env() -> None:
    # Before any JAX import in this process: CPU only, one thread, no preallocation.
    os.environ.setdefault("JAX_PLATFORMS", "cpu")
    os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1")
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    os.environ.setdefault("NUMBA_NUM_THREADS", "1")


def run_shard(cfg: GenerationConfig, k: int, out: pathlib.Path) -> dict:
    """Solve shard k's problems and write its HDF5 file atomically; returns its summary."""
    _worker_env()
    from socdiff_jax.data import global_expert

    a, b = shard_ranges(cfg.n, cfg.shard_size)[k]
    t_wall, t_cpu = time.perf_counter(), time.process_time()
    rows, attempts = [], []
    cache = _SlotCache(cfg) if cfg.per_scene > 0 and cfg.scenes != ("toy",) else None
    for i in range(a, b):
        try:
            scene, ptype, rng, prob = cache.problem(i) if cache else make_problem(cfg, i)
        except Exception as exc:  # noqa: BLE001 - a scene sampler giving up is a counted failure
            scene, ptype, _ = problem_assignment(cfg, i)
            if cache:
                scene = slot_scene_type(cfg, i // cfg.per_scene)
            attempts.append({"index": i, "scene_type": scene, "problem_type": ptype,
                             "status": "problem_generation_failed", "error": repr(exc)[:200]})
            continue
        if prob.goals is None:
            attempts.append({"index": i, "scene_type": scene, "problem_type": ptype, "status": "no_goal_q"})
            continue
        res = global_expert.plan_global(
            prob.start, prob.goals, prob.is_valid,
            motion_valid=getattr(prob, "motion_valid", None), accept=prob.accept, rng=rng,
            shortcut_valid=getattr(prob, "shortcut_valid", None),
            seed=problem_seed(cfg, i), cfg=cfg.expert,
        )
        attempts.append({"index": i, "scene_type": scene, "problem_type": ptype, "status": res.status,
                         "times": {kk: round(v, 5) for kk, v in res.times.items()}})
        hyb = None
        if cfg.hybrid and cfg.hybrid_expert == "planned":
            from socdiff_jax.data.hybrid_planned import plan_hybrid_planned

            hyb = plan_hybrid_planned(prob.start, prob.goal_position, prob.goal_quat, prob.is_valid,
                                      motion_valid=getattr(prob, "motion_valid", None), accept=prob.accept,
                                      obstacles=getattr(prob, "obstacles", None), seed=problem_seed(cfg, i))
        elif cfg.hybrid:
            from socdiff_jax.data.hybrid_expert import plan_hybrid

            hyb = plan_hybrid(prob.start, prob.goal_position, prob.goal_quat, prob.is_valid,
                              motion_valid=getattr(prob, "motion_valid", None), accept=prob.accept)
        if hyb is not None:
            attempts[-1]["hybrid_status"] = hyb.status
            attempts[-1]["times"]["hybrid"] = round(hyb.times.get("total", 0.0), 5)
        # Keep a problem that either expert solved (masks say which).
        if res.waypoints is not None or (hyb is not None and hyb.waypoints is not None):
            rows.append((i, scene, ptype, prob, res, hyb))
    summary = {
        "shard": k, "first": a, "end": b, "solved": sum(r[4].waypoints is not None for r in rows),
        "wall_s": time.perf_counter() - t_wall, "cpu_s": time.process_time() - t_cpu, "attempts": attempts,
    }
    write_shard(shard_path(out, k), rows, summary)
    return summary


def write_shard(path: pathlib.Path, rows: Sequence, summary: dict) -> None:
    """Write solved problems (index, scene, ptype, problem, ExpertResult) to an HDF5 shard atomically."""
    import h5py

    n = len(rows)
    arrays = {
        # Zeros where the global expert failed (global_success False): filter before training.
        "global_solutions": np.zeros((n, HORIZON, 7), np.float32),
        "global_success": np.zeros((n,), bool),
        "cuboid_centers": np.zeros((n, MAX_CUBOIDS, 3), np.float32),
        "cuboid_dims": np.zeros((n, MAX_CUBOIDS, 3), np.float32),
        "cuboid_quaternions": np.zeros((n, MAX_CUBOIDS, 4), np.float32),
        "cylinder_centers": np.zeros((n, MAX_CYLINDERS, 3), np.float32),
        "cylinder_radii": np.zeros((n, MAX_CYLINDERS, 1), np.float32),
        "cylinder_heights": np.zeros((n, MAX_CYLINDERS, 1), np.float32),
        "cylinder_quaternions": np.zeros((n, MAX_CYLINDERS, 4), np.float32),
        "scene_type": np.zeros((n,), np.int8),
        "problem_type": np.zeros((n,), np.int8),
        "problem_index": np.zeros((n,), np.int64),
        "start": np.zeros((n, 7), np.float32),
        "goal": np.zeros((n, 7), np.float32),
        "goal_position": np.zeros((n, 3), np.float32),
        "goal_quaternion": np.zeros((n, 4), np.float32),
        "duration": np.zeros((n,), np.float32),
        # Hybrid expert on the same problems; zeros where it failed (hybrid_success False).
        "hybrid_solutions": np.zeros((n, HORIZON, 7), np.float32),
        "hybrid_success": np.zeros((n,), bool),
        "hybrid_goal_position": np.zeros((n, 3), np.float32),
        "hybrid_goal_quaternion": np.zeros((n, 4), np.float32),
        # The problem's target and negative volumes (M-pi-nets' success needs them).
        "target_center": np.zeros((n, 3), np.float32),
        "target_dims": np.zeros((n, 3), np.float32),
        "target_quaternion": np.tile(np.float32([1, 0, 0, 0]), (n, 1)),
        "negative_centers": np.zeros((n, MAX_NEGATIVE_VOLUMES, 3), np.float32),
        "negative_dims": np.zeros((n, MAX_NEGATIVE_VOLUMES, 3), np.float32),
        "negative_quaternions": np.tile(np.float32([1, 0, 0, 0]), (n, MAX_NEGATIVE_VOLUMES, 1)),
        "negative_count": np.zeros((n,), np.int8),
    }
    ident = np.array([1.0, 0.0, 0.0, 0.0])
    for r, (i, scene, ptype, prob, res, hyb) in enumerate(rows):
        if hyb is not None and hyb.waypoints is not None:
            arrays["hybrid_solutions"][r] = hyb.waypoints
            arrays["hybrid_success"][r] = True
            arrays["hybrid_goal_position"][r] = hyb.revised_goal_position
            arrays["hybrid_goal_quaternion"][r] = hyb.revised_goal_quat
        ob = prob.obstacles
        if res.waypoints is not None:
            arrays["global_solutions"][r] = res.waypoints
            arrays["global_success"][r] = True
            arrays["goal"][r] = res.waypoints[-1]
            arrays["duration"][r] = res.duration
        else:
            arrays["goal"][r] = hyb.waypoints[-1]
            arrays["duration"][r] = np.nan
        arrays["cuboid_centers"][r] = _pad(ob["cuboid_centers"], MAX_CUBOIDS, 3)
        arrays["cuboid_dims"][r] = _pad(ob["cuboid_dims"], MAX_CUBOIDS, 3)
        arrays["cuboid_quaternions"][r] = _pad(ob["cuboid_quats"], MAX_CUBOIDS, 4, ident)
        arrays["cylinder_centers"][r] = _pad(ob["cylinder_centers"], MAX_CYLINDERS, 3)
        arrays["cylinder_radii"][r] = _pad(ob["cylinder_radii"], MAX_CYLINDERS, 1)
        arrays["cylinder_heights"][r] = _pad(ob["cylinder_heights"], MAX_CYLINDERS, 1)
        arrays["cylinder_quaternions"][r] = _pad(ob["cylinder_quats"], MAX_CYLINDERS, 4, ident)
        arrays["scene_type"][r] = SCENE_TYPES.index(scene) if scene in SCENE_TYPES else -1
        arrays["problem_type"][r] = PROBLEM_TYPES.index(ptype)
        arrays["problem_index"][r] = i
        arrays["start"][r] = prob.start
        arrays["goal_position"][r] = prob.goal_position
        arrays["goal_quaternion"][r] = prob.goal_quat
        spec = getattr(prob, "spec", None)
        if spec is not None:
            tv = spec.target_volume
            arrays["target_center"][r], arrays["target_dims"][r], arrays["target_quaternion"][r] = (
                tv.center, tv.dims, tv.quat_wxyz)
            negs = spec.negative_volumes[:MAX_NEGATIVE_VOLUMES]
            arrays["negative_count"][r] = len(negs)
            for m, box in enumerate(negs):
                arrays["negative_centers"][r, m] = box.center
                arrays["negative_dims"][r, m] = box.dims
                arrays["negative_quaternions"][r, m] = box.quat_wxyz
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    with h5py.File(tmp, "w") as f:
        for key, v in arrays.items():
            f.create_dataset(key, data=v)
        f.attrs["format"] = SHARD_FORMAT
        f.attrs["scene_types"] = json.dumps(SCENE_TYPES)
        f.attrs["problem_types"] = json.dumps(PROBLEM_TYPES)
        f.attrs["summary"] = json.dumps(summary)
    os.replace(tmp, path)


def read_shard_summary(path: pathlib.Path) -> dict | None:
    """The summary of a finished shard, None if the file is missing or unreadable."""
    import h5py

    try:
        with h5py.File(path, "r") as f:
            return json.loads(f.attrs["summary"])
    except (OSError, KeyError, ValueError):
        return None


# ------------------------------------------------------------------ the run


def _run_shard_star(args):
    cfg, k, out, delay = args
    summary = run_shard(cfg, k, out)
    time.sleep(delay)
    return summary


def generate(cfg: GenerationConfig, out, *, workers: int = 1, progress: bool = True, shard_delay: float = 0.0,
             shards: range | None = None) -> dict:
    """Run (or resume) a generation into `out`; returns the data card dict.

    shards: only these shard indices (default all); the others stay to a later call with the same
    configuration (the test-set builder runs a family's shards in rounds and stops once it has enough).
    """
    import multiprocessing as mp

    from tqdm import tqdm

    out = pathlib.Path(out)
    out.mkdir(parents=True, exist_ok=True)
    cfg_path = out / "config.json"
    if cfg_path.exists():
        try:
            old = json.loads(cfg_path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise ValueError(f"{cfg_path}: cannot read this run's configuration ({exc}); "
                             "use a new --out, or delete the file to start the run over") from None
        now = cfg.to_json()
        if old != now:
            diff = ", ".join(f"{k}: {old.get(k)!r} there, {now.get(k)!r} now"
                             for k in sorted(set(old) | set(now)) if old.get(k) != now.get(k))
            raise ValueError(f"{cfg_path}: a different configuration was used in this directory ({diff}); "
                             "rerun with the same options, or use a new --out")
    else:
        tmp = cfg_path.with_suffix(".tmp")
        tmp.write_text(json.dumps(cfg.to_json(), indent=1))
        os.replace(tmp, cfg_path)
    ranges = shard_ranges(cfg.n, cfg.shard_size)
    wanted = range(len(ranges)) if shards is None else [k for k in shards if 0 <= k < len(ranges)]
    todo = [k for k in wanted if read_shard_summary(shard_path(out, k)) is None]
    bar = tqdm(total=len(wanted), initial=len(wanted) - len(todo), unit="shard", disable=not progress,
               desc="experts" if shards is None else f"experts (shards {wanted[0] if wanted else 0}-"
                                                      f"{wanted[-1] if wanted else 0} of {len(ranges)})")
    if todo:
        if workers <= 1:
            for k in todo:
                _run_shard_star((cfg, k, out, shard_delay))
                bar.update(1)
        else:
            # Spawned (not forked) workers: OMPL, numba and JAX state must not be inherited.
            ctx = mp.get_context("spawn")
            with ctx.Pool(workers) as pool:
                for _ in pool.imap_unordered(_run_shard_star, [(cfg, k, out, shard_delay) for k in todo]):
                    bar.update(1)
    bar.close()
    card = data_card(out, cfg, workers=workers)
    return card


def merge(out, dest=None) -> pathlib.Path:
    """Concatenate every shard of `out` (in shard order) into one HDF5 file."""
    import h5py

    out = pathlib.Path(out)
    dest = pathlib.Path(dest) if dest else out / "merged.h5"
    paths = sorted((out / "shards").glob("shard_*.h5"))
    data: dict = {}
    for p in paths:
        try:
            with h5py.File(p, "r") as f:
                for key in f.keys():
                    data.setdefault(key, []).append(f[key][()])
        except (OSError, KeyError, ValueError) as exc:
            from socdiff_jax.cli import InputError

            raise InputError(f"{p}: unreadable shard (torn, or not written by this run): {exc}; delete it "
                             "and rerun `socdiff data generate` with the same options to regenerate it") from None
    tmp = dest.with_name(dest.name + ".tmp")
    with h5py.File(tmp, "w") as f:
        for key, parts in data.items():
            f.create_dataset(key, data=np.concatenate(parts))
        f.attrs["format"] = "socdiff.expert_data/1"
        f.attrs["scene_types"] = json.dumps(SCENE_TYPES)
        f.attrs["problem_types"] = json.dumps(PROBLEM_TYPES)
        f.attrs["shards"] = len(paths)
    os.replace(tmp, dest)
    return dest


def data_card(out, cfg: GenerationConfig, *, workers: int = 1) -> dict:
    """Counts per scene and problem type, solve rates, failure reasons and throughput; writes JSON + Markdown."""
    out = pathlib.Path(out)
    per: dict = {}
    wall = cpu = 0.0
    stage_time: dict = {}
    shards = 0
    for k in range(len(shard_ranges(cfg.n, cfg.shard_size))):
        s = read_shard_summary(shard_path(out, k))
        if s is None:
            continue
        shards += 1
        wall += s["wall_s"]
        cpu += s["cpu_s"]
        for a in s["attempts"]:
            key = (a["scene_type"], a["problem_type"])
            d = per.setdefault(key, {"attempted": 0, "solved": 0, "failures": {}, "expert_s": 0.0,
                                     "hybrid_solved": 0, "hybrid_failures": {}})
            hs = a.get("hybrid_status")
            if hs == "ok":
                d["hybrid_solved"] += 1
            elif hs is not None:
                d["hybrid_failures"][hs] = d["hybrid_failures"].get(hs, 0) + 1
            d["attempted"] += 1
            d["expert_s"] += a.get("times", {}).get("total", 0.0)
            if a["status"] == "ok":
                d["solved"] += 1
            else:
                d["failures"][a["status"]] = d["failures"].get(a["status"], 0) + 1
            for st, v in a.get("times", {}).items():
                stage_time[st] = stage_time.get(st, 0.0) + v
    solved = sum(d["solved"] for d in per.values())
    attempted = sum(d["attempted"] for d in per.values())
    card = {
        "config": cfg.to_json(),
        "shards_done": shards,
        "shards_total": len(shard_ranges(cfg.n, cfg.shard_size)),
        "attempted": attempted,
        "global_solved": solved,
        "global_solve_rate": solved / max(attempted, 1),
        "per_scene_problem": [
            {"scene_type": s, "problem_type": p, **d, "solve_rate": d["solved"] / max(d["attempted"], 1)}
            for (s, p), d in sorted(per.items())
        ],
        "failure_reasons": _sum_failures(per),
        "worker_wall_s": wall,
        "worker_cpu_s": cpu,
        # One shard runs on one core: worker wall time is core time.
        "trajectories_per_s_per_core": solved / wall if wall > 0 else None,
        # Expert only (problem sampling and IK excluded): what a faster scene sampler would reach.
        "expert_trajectories_per_s_per_core": solved / stage_time["total"] if stage_time.get("total") else None,
        "per_scene": _per_scene(per),
        "stage_seconds": stage_time,
        "workers": workers,
        "hybrid_expert": (f"{_HYBRID_EXPERT_TEXT[cfg.hybrid_expert]}, run on every problem" if cfg.hybrid
                          else "not run"),
        "hybrid_solved": sum(d["hybrid_solved"] for d in per.values()),
        "hybrid_failure_reasons": _sum_failures({k: {"failures": d["hybrid_failures"]} for k, d in per.items()}),
    }
    from socdiff_jax.scene.io import atomic_write

    text = json.dumps(card, indent=1)
    atomic_write(out / "data_card.json", lambda f: f.write(text))
    atomic_write(out / "data_card.md", lambda f: f.write(_card_markdown(card)))
    return card


def _per_scene(per: dict) -> dict:
    out: dict = {}
    for (scene, _), d in per.items():
        o = out.setdefault(scene, {"attempted": 0, "solved": 0, "expert_s": 0.0})
        for k in o:
            o[k] += d[k]
        o["hybrid_solved"] = o.get("hybrid_solved", 0) + d["hybrid_solved"]
    for o in out.values():
        o["solve_rate"] = o["solved"] / max(o["attempted"], 1)
        o["expert_trajectories_per_s_per_core"] = o["solved"] / o["expert_s"] if o["expert_s"] > 0 else None
    return out


def _sum_failures(per: dict) -> dict:
    tot: dict = {}
    for d in per.values():
        for k, v in d["failures"].items():
            tot[k] = tot.get(k, 0) + v
    return tot


def _card_markdown(card: dict) -> str:
    lines = [
        "# Expert data card",
        "",
        f"- problems attempted: {card['attempted']}, global expert solved: {card['global_solved']} "
        f"({100 * card['global_solve_rate']:.1f}%)",
        f"- shards: {card['shards_done']} / {card['shards_total']}",
        f"- throughput: {card['trajectories_per_s_per_core']} trajectories / s / core "
        f"(worker wall {card['worker_wall_s']:.1f} s, problem sampling included); expert alone: "
        f"{card['expert_trajectories_per_s_per_core']} / s / core",
        f"- failure reasons: {card['failure_reasons']}",
        f"- hybrid expert: {card['hybrid_expert']}; solved {card['hybrid_solved']} "
        f"; failures {card['hybrid_failure_reasons']}",
        "",
        "| scene | problem type | attempted | solved | rate | failures |",
        "|---|---|---|---|---|---|",
    ]
    for s, o in sorted(card["per_scene"].items()):
        lines.insert(7, f"- {s}: {o['solved']} / {o['attempted']} solved, expert "
                        f"{o['expert_trajectories_per_s_per_core']} trajectories / s / core")
    for r in card["per_scene_problem"]:
        lines.append(f"| {r['scene_type']} | {r['problem_type']} | {r['attempted']} | {r['solved']} | "
                     f"{100 * r['solve_rate']:.1f}% | {r['failures']} |")
    return "\n".join(lines) + "\n"


__all__ = ["GenerationConfig", "STATUSES", "generate", "merge", "data_card", "run_shard", "problem_assignment"]
