"""Evaluate a planner on a problem set: chunked, resumable, M-pi-nets' metrics and both success criteria.

Layout of an evaluation folder `out_dir`:
  run.json            what the run is (chunk size, meta settings, and "planner": every field of the planner's
                      config, flattened by `config_record`); a resume must match it; and "calls", one
                      entry per call that planned into the folder: date, machine, card, device, commit;
  results_XXXX.jsonl  one JSON object per problem of chunk XXXX (problems [XXXX*P, (XXXX+1)*P)),
                      written to a temporary file and os.replace'd: a chunk file is whole or absent;
  results_packed.jsonl.gz  finished chunks' records packed into one gzipped file (`pack_results`, for
                      committed folders: about 6x smaller); read and resumed from like the chunk files;
  summary.json        aggregate numbers (overall, per scene type, per problem type) + device/date/commit;
  summary.md          the same as Markdown tables.
Chunk c is planned with key fold_in(key, c), so a resumed run plans every chunk exactly as an
uninterrupted one would. A chunk file is reused only if each of its records names the same
problem index and problem digest (sha256 of the problem's JSON) as the current problem list.
"""
from __future__ import annotations

import contextlib
import dataclasses
import fcntl
import gzip
import hashlib
import json
import math
import pathlib
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from socdiff_jax import metrics as metrics_lib

NAMED_SETS = ("global", "both", "hybrid")
#: Where `evaluate` looks for named sets unless told otherwise (`socdiff data testsets --out`).
DEFAULT_TESTSETS_DIR = "data/testsets/v2"  # 1,800 problems per set in M-pi-nets' mix (also: v1, pilot)
RESULT_FORMAT = "socdiff.evaluation_result/1"
SUMMARY_FORMAT = "socdiff.evaluation/1"
RUN_FORMAT = "socdiff.evaluation_run/1"
TESTSET_FORMAT = "socdiff.testset/1"
#: Cap on configurations densified by the final check of one trajectory (a 50-waypoint plan of
#: ordinary length needs a few hundred at 0.05 rad); longer ones are checked at a coarser step.
MAX_CHECKED_CONFIGS = 20000
#: Plan-time percentile reported besides mean and median (cuRobo / M-pi-nets style tail).
TIME_PERCENTILE = 98


@dataclasses.dataclass(frozen=True)
class EvaluateConfig:
    """One evaluation run.

    Attributes:
      set: "global" | "both" | "hybrid" (looked up in testsets_dir) or a problem-set file path.
      n: evaluate n problems (None: all), chosen by `select`.
      select: "first" (the first n) or "spread" (n evenly spaced: keeps the set's scene mix).
      chunk: P, problems per chunk (one plan_batch call and one results file each).
      testsets_dir: folder of the named sets (`<name>.h5`).
      time_limit: seconds; no new chunk starts once the next one would end after it (None: no limit).
      k, start, on, mode, w, lam: guidance settings (mode "off" = no guidance, i.e. start "off"); w None:
        `guidance.DEFAULT_W`, or with a variant its own scale (the paper's 0.1 unless "+w:X").
      step_space: the guidance step's space, "radians" (default) or "model" (`GuidanceConfig.step_space`;
        ignored with a variant, whose name says it).
      variant: a named planner variant instead of start / on / mode (`planner.variant_config`, e.g.
        "dynamic+rad", "fixed:32+gclip:1", "dynamic%norm"); w and lam still apply. None: not used.
      model_dir: model directory (None: the planner's default).
      seed: PRNG seed of the run.
      use_goal_q: give the planner the stored goal configuration (default: pose only, IK in the planner).
      save_trajectories: keep each chosen trajectory (H, 7) in its result record.
      dt: seconds between waypoints for SPARC.
    """

    set: str = "global"
    n: int | None = None
    select: str = "first"
    chunk: int = 8
    testsets_dir: str = DEFAULT_TESTSETS_DIR
    time_limit: float | None = None
    k: int = 500
    start: Any = "dynamic"
    on: str = "x0"
    mode: str = "sum"
    w: float | None = None
    lam: float = 0.1
    model_dir: str | None = None
    seed: int = 0
    use_goal_q: bool = False
    save_trajectories: bool = False
    dt: float = metrics_lib.DT
    variant: str | None = None
    step_space: str = "radians"

    def guidance_config(self):
        """The planner's GuidanceConfig for k / start / on / mode (or the named variant, with w and lam)."""
        from socdiff_jax import guidance

        if self.variant is not None:
            return self.planner_config().guidance
        start, mode = self.start, self.mode
        if mode == "off":
            start, mode = "off", "sum"
        return guidance.GuidanceConfig(K=self.k, start=start, on=self.on, mode=mode, lam=self.lam,
                                       step_space=self.step_space, **self._w())

    def planner_config(self):
        """planner.PlannerConfig with this run's guidance settings."""
        from socdiff_jax import planner

        if self.variant is not None:
            return planner.variant_config(self.variant, K=self.k, lam=self.lam, **self._w())
        return planner.PlannerConfig(guidance=self.guidance_config())

    def set_path(self) -> pathlib.Path:
        """The problem-set file this run reads."""
        return resolve_set(self.set, self.testsets_dir)

    def _w(self) -> dict:
        """{"w": w} when set, else {}: GuidanceConfig's default (guidance.DEFAULT_W) or the variant's own."""
        return {} if self.w is None else {"w": self.w}

    def planner_meta(self) -> dict:
        """The settings a resumed run must share (not n, time_limit, paths of outputs); w is the scale the
        planner uses (the default's or the variant's when w is None), so a folder of an explicit --w resumes
        without it when the two agree."""
        return {"k": self.k, "start": self.start, "on": self.on, "mode": self.mode, "w": self.guidance_config().w,
                "lam": self.lam,
                "model_dir": self.model_dir,
                "seed": self.seed, "use_goal_q": self.use_goal_q, "dt": self.dt,
                **({"variant": self.variant} if self.variant is not None else {})}


# ----------------------------------------------------------------------------- problem sets


#: The source checkout this package sits in (where `data/testsets/` ships).
_CHECKOUT = pathlib.Path(__file__).resolve().parents[1]


def testsets_candidates(testsets_dir) -> list[pathlib.Path]:
    """Where a --testsets-dir value may point, in order: the path as given (relative to the working directory),
    the same path inside the source checkout, and a bare build name (v1, v2, pilot) under its data/testsets/."""
    d = pathlib.Path(testsets_dir)
    out = [d]
    if not d.is_absolute():
        out += [_CHECKOUT / d, _CHECKOUT / "data" / "testsets" / d]
    return list(dict.fromkeys(out))


def resolve_set(name_or_path: str, testsets_dir=DEFAULT_TESTSETS_DIR) -> pathlib.Path:
    """A named set -> `<testsets_dir>/<name>.h5` (testsets_dir as in `testsets_candidates`, so the named sets are
    found from any working directory and `v2` names data/testsets/v2); anything else is taken as a file path."""
    from socdiff_jax.cli import InputError

    if name_or_path in NAMED_SETS:
        tried = [d / f"{name_or_path}.h5" for d in testsets_candidates(testsets_dir)]
        for path in tried:
            if path.is_file():
                return path
        raise InputError(f"{tried[0]}: no such file (test set {name_or_path!r}; also looked for "
                         f"{', '.join(str(p) for p in tried[1:]) or 'nothing else'}; build it with "
                         f"`socdiff data testsets --out {testsets_dir}` or pass --testsets-dir)")
    path = pathlib.Path(name_or_path)
    if not path.is_file():
        raise InputError(f"{path}: no such file (--set takes {'|'.join(NAMED_SETS)} or a problem-set file)")
    return path


def is_testset_file(path) -> bool:
    """Whether `path` is a test-set HDF5 file (`socdiff data testsets`; its format attribute, or for older files a
    `start` dataset beside expert solutions, in the file or in a sidecar archive) rather than a problem set."""
    path = pathlib.Path(path)
    if path.suffix.lower() not in (".h5", ".hdf5"):
        return False
    import h5py

    try:
        with h5py.File(path, "r") as f:
            return f.attrs.get("format") == TESTSET_FORMAT or ("start" in f and (
                "global_solutions" in f or "hybrid_solutions" in f or "solutions_file" in f.attrs))
    except OSError:
        return False


def load_testset(path, *, use_goal_q: bool = False) -> list:
    """Read a `socdiff.testset/1` HDF5 file (M-pi-nets layout) into ProblemSpecs.

    The goal is the stored right_gripper pose (revised in hindsight for hybrid / both); the goal
    configuration (the solving expert's last waypoint: hybrid for revised sets, global otherwise)
    is attached only with use_goal_q. Target and negative volumes are read when the file has them
    (`target_*`, `negative_*`); older files without them get io's default 5 cm cube at the goal.
    Padding primitives (zero size) are dropped.
    """
    import h5py

    from socdiff_jax.cli import InputError
    from socdiff_jax.scene import io
    from socdiff_jax.scene.types import PROBLEM_TYPES, SCENE_TYPES

    path = pathlib.Path(path)
    need = ("start", "goal_position", "goal_quaternion", "scene_type", "problem_type", "cuboid_centers",
            "cuboid_dims", "cuboid_quaternions", "cylinder_centers", "cylinder_radii", "cylinder_heights",
            "cylinder_quaternions")
    with h5py.File(path, "r") as f:
        for k in need:
            if k not in f:
                raise InputError(f"{path}: field '{k}': missing dataset")
        a = {k: f[k][()] for k in f}
        rule = f.attrs.get("rule", "")
        side = f.attrs.get("solutions_file")
        scene_names = json.loads(f.attrs["scene_types"]) if "scene_types" in f.attrs else list(SCENE_TYPES)
        problem_names = json.loads(f.attrs["problem_types"]) if "problem_types" in f.attrs else list(PROBLEM_TYPES)
    revised = rule in ("hybrid", "both")
    sol_key = "hybrid_solutions" if revised else "global_solutions"
    if use_goal_q and side and sol_key not in a:  # solutions kept beside the file (testsets' "archive")
        from socdiff_jax.data.testsets import read_solutions

        a.update(read_solutions(path, side))
    specs = []
    for i in range(a["start"].shape[0]):
        si, pi = int(a["scene_type"][i]), int(a["problem_type"][i])
        extra = {"testset_row": i}
        if "problem_index" in a:
            extra["problem_index"] = int(a["problem_index"][i])
        if 0 <= si < len(scene_names) and scene_names[si] in SCENE_TYPES:
            scene = scene_names[si]
        else:  # the builder's toy family (-1): evaluated as tabletop, reported under its own name
            scene, extra["scene_family"] = "tabletop", "toy"
        if not 0 <= pi < len(problem_names) or problem_names[pi] not in PROBLEM_TYPES:
            raise InputError(f"{path}: field 'problem_type[{i}]': {pi} is not a known problem type")
        cd = np.asarray(a["cuboid_dims"][i], np.float64)
        kc = np.all(cd > 0, axis=-1)
        yr = np.asarray(a["cylinder_radii"][i], np.float64).reshape(-1)
        yh = np.asarray(a["cylinder_heights"][i], np.float64).reshape(-1)
        ky = (yr > 0) & (yh > 0)
        pos = np.asarray(a["goal_position"][i], np.float64)
        quat = np.asarray(a["goal_quaternion"][i], np.float64)
        quat = quat / np.linalg.norm(quat)  # stored as float32: renormalise for io's unit check
        goal_q = None
        if use_goal_q and sol_key in a:
            goal_q = np.asarray(a[sol_key][i, -1], np.float64)
        elif use_goal_q and "goal" in a:
            goal_q = np.asarray(a["goal"][i], np.float64)
        spec = io.ProblemSpec(
            scene_type=scene, problem_type=problem_names[pi], start=np.asarray(a["start"][i], np.float64),
            goal_position=pos, goal_quat_wxyz=quat, goal_q=goal_q,
            target_volume=_box(io, a, "target", i) if "target_dims" in a and np.all(a["target_dims"][i] > 0)
            else io.default_target_volume(pos, quat),
            negative_volumes=tuple(_box(io, a, "negative", i, m) for m in range(int(a["negative_count"][i])))
            if "negative_count" in a else (),
            cuboid_centers=np.asarray(a["cuboid_centers"][i], np.float64)[kc], cuboid_dims=cd[kc],
            cuboid_quats=np.asarray(a["cuboid_quaternions"][i], np.float64)[kc],
            cylinder_centers=np.asarray(a["cylinder_centers"][i], np.float64)[ky], cylinder_radii=yr[ky],
            cylinder_heights=yh[ky], cylinder_quats=np.asarray(a["cylinder_quaternions"][i], np.float64)[ky],
            extra=extra)
        specs.append(_clip_start(io, spec, f"{path}: problem {i}"))
    return specs


def _box(io, a: dict, prefix: str, i: int, m: int | None = None):
    """io.Box from the test-set arrays `<prefix>_center(s)/dims/quaternion(s)` of row i (slot m)."""
    plural = "s" if m is not None else ""
    sel = (i,) if m is None else (i, m)
    quat = np.asarray(a[f"{prefix}_quaternion{plural}"][sel], np.float64)
    return io.Box(center=np.asarray(a[f"{prefix}_center{plural}"][sel], np.float64),
                  dims=np.asarray(a[f"{prefix}_dims"][sel], np.float64), quat_wxyz=quat / np.linalg.norm(quat))


def _clip_start(io, spec, source):
    """float32 storage can put a limit-touching start a hair outside: clip within 1e-4 rad, then validate."""
    from socdiff_jax.robot import panda

    lo, hi = panda.JOINT_LIMITS[:, 0], panda.JOINT_LIMITS[:, 1]
    fix = {}
    for name in ("start", "goal_q"):
        q = getattr(spec, name)
        if q is not None and np.all(q >= lo - 1e-4) and np.all(q <= hi + 1e-4):
            fix[name] = np.clip(q, lo, hi)
    return io.validate_spec(spec.replace(**fix), source)


def spread_indices(total: int, n: int) -> np.ndarray:
    """n indices evenly spaced over range(total) (all of them if n >= total), ascending, distinct."""
    if n >= total:
        return np.arange(total)
    return np.unique(np.round(np.linspace(0, total - 1, n)).astype(int))


def load_problems(path, n: int | None = None, *, use_goal_q: bool = False, select: str = "first") -> list:
    """Problems of a test-set file (socdiff.testset/1) or any file `scene.io.load_problem_set` reads.

    select: with n, "first" keeps the first n problems; "spread" keeps n evenly spaced ones. Our sets
    list their scene families in order (M-pi-nets' mix), so "spread" keeps that mix in a subset.
    """
    if select not in ("first", "spread"):
        raise ValueError(f"load_problems: select must be 'first' or 'spread', got {select!r}")
    from socdiff_jax.scene import io

    path = pathlib.Path(path)
    if is_testset_file(path):
        specs = load_testset(path, use_goal_q=use_goal_q)
    else:
        specs = io.load_problem_set(path)
        if not use_goal_q:
            specs = [s.replace(goal_q=None) for s in specs]
    if n is None:
        return specs
    if select == "spread":
        return [specs[i] for i in spread_indices(len(specs), n)]
    return specs[:n]


def problem_digest(spec) -> str:
    """16 hex digits of sha256 over the problem's canonical JSON."""
    from socdiff_jax.scene import io

    text = json.dumps(io.spec_to_dict(spec), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def save_problem_subset(specs: Sequence, path) -> list[str]:
    """Write specs as a problem-set file (`scene.io.save_problem_set`) and read it back: the digests of the written
    problems, in order, which are the given problems' own (so evaluation folders planned on the subset pair with
    the full set's records by digest). ValueError if the file reads back with other problems or another order."""
    from socdiff_jax.scene import io

    digests = [problem_digest(s) for s in specs]
    io.save_problem_set(list(specs), path)
    if [problem_digest(s) for s in load_problems(path)] != digests:
        raise ValueError(f"{path}: the written problems do not read back with their source digests")
    return digests


# ----------------------------------------------------------------------------- one problem


def _jsonable(x):
    """numpy / non-finite values -> plain JSON (NaN and inf become None)."""
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (np.bool_, bool)):
        return bool(x)
    if isinstance(x, (np.integer, int)):
        return int(x)
    if isinstance(x, (np.floating, float)):
        return float(x) if math.isfinite(float(x)) else None
    return x


_CHECK_KEYS = ("collision_free", "self_collision_free", "within_joint_limits", "in_target_volume",
               "outside_negative_volumes", "success_paper", "success_mpinets", "first_collision",
               "num_checked_configurations", "collision_free_at_waypoints", "self_collision_free_at_waypoints",
               "success_paper_waypoints", "success_mpinets_waypoints")


def score_trajectory(spec, waypoints: np.ndarray, *, dt: float = metrics_lib.DT,
                     resolution_rad: float | None = None) -> dict:
    """Final mesh check (check_problem) + metrics of one trajectory (H, 7) -> flat JSON-able dict."""
    from socdiff_jax.check import DEFAULT_RESOLUTION_RAD, check_problem

    w = np.asarray(waypoints, np.float64)
    assert w.ndim == 2 and w.shape[1] == 7, w.shape
    m = metrics_lib.trajectory_metrics(w, spec.goal_position, spec.goal_quat_wxyz, dt)
    res = resolution_rad or DEFAULT_RESOLUTION_RAD
    if not np.all(np.isfinite(w)):
        check = {k: False for k in _CHECK_KEYS}
        check.update(first_collision=None, num_checked_configurations=0)
    else:
        # a wild trajectory (e.g. an untrained model's, hundreds of radians long) would densify into
        # millions of checks: coarsen the step for it alone so about MAX_CHECKED_CONFIGS (+ H) are checked
        n = int(np.sum(np.maximum(1, np.ceil(np.max(np.abs(np.diff(w, axis=0)), axis=1) / res))))
        if n > MAX_CHECKED_CONFIGS:
            res = res * n / MAX_CHECKED_CONFIGS
        rep = check_problem(spec, w, resolution_rad=res)
        check = {k: rep[k] for k in _CHECK_KEYS}
    check["check_resolution_rad"] = res
    # position / orientation errors: the float64 numpy FK of metrics (check_problem's agree to ~1e-6)
    return {**check, **m}


def _plan_fields(result) -> dict:
    """The PlanResult fields a record keeps (duck-typed: any object with those attributes)."""
    g = lambda name, default=None: getattr(result, name, default)
    timings = g("timings") or {}
    u = u_prefix_of(g("u_curve"), g("start_step"))
    return {
        "planner_success": g("success"),
        "start_step": g("start_step"),
        "num_checked": g("num_checked"),
        "candidate_index": g("index"),
        "goal_from_ik": g("goal_from_ik"),
        "ik_ok": g("ik_ok"),
        "timings": {k: float(v) for k, v in timings.items()},
        "cost": (float(np.asarray(result.costs)[result.index])
                 if g("costs") is not None and g("index") is not None else None),
        "u_prefix": u,
        "start_is_warmup": start_is_warmup(u, g("start_step")),
        "attempts": int(g("attempts", 1)),  # 1 + the retries run (PlannerConfig.retry_w)
        "w_factor": float(g("w_factor", 1.0)),  # the returned attempt's factor of w
        **_candidate_limits(g("candidates")),
    }


def _candidate_limits(candidates) -> dict:
    """How the K candidates sit against the joint limits: how many stay within them, and the median over
    candidates of each one's largest excess in radians ({} when the result carries no candidates)."""
    if candidates is None:
        return {}
    from socdiff_jax.check import limit_excess, within_limits

    c = np.asarray(candidates, np.float64)
    if c.ndim != 3:
        return {}
    inside = within_limits(c).all(axis=1)  # (K,): every waypoint within the limits
    ex = limit_excess(c).max(axis=1)  # (K,) nan where a candidate is not finite
    return {"candidates_within_limits": int(inside.sum()), "candidates": int(c.shape[0]),
            "candidates_median_limit_excess_rad": float(np.nanmedian(ex)) if np.isfinite(ex).any() else None}


#: |U_t - 1| at or under this at every step from T to the start: one sample held all the softmax weight.
WARMUP_TOL = 1e-3


def start_is_warmup(u_prefix, start_step) -> bool | None:
    """True when U_t stayed at 1 from T down to a (fired) start: the dynamic start was then set by
    the EMA's warm-up alone (t = 227 at gamma 0.9, epsilon 5e-3), the same for every such problem."""
    if u_prefix is None or start_step is None or int(start_step) <= 0:
        return None
    u = np.asarray(u_prefix, np.float64)
    if u.size == 0:
        return None
    return bool(np.max(np.abs(u - 1.0)) <= WARMUP_TOL)


def u_prefix_of(u_curve, start_step) -> list | None:
    """U_t for t = T, T-1, ..., start step: the unguided part of the curve the detector saw
    (the whole curve when guidance never started), 5 significant digits; None when not computed.

    Kept per problem so that detectors with other gamma / epsilon can be replayed offline
    (`experiments/detector_replay.py`) for every start at or before the recorded one.
    """
    if u_curve is None:
        return None
    u = np.asarray(u_curve, np.float64).reshape(-1)
    if u.size == 0 or not np.any(u):
        return None
    s = int(start_step) if start_step is not None and int(start_step) > 0 else 1
    return [float(f"{x:.5g}") for x in u[s - 1:][::-1]]


def _scene_label(spec) -> str:
    return spec.extra.get("scene_family", spec.scene_type) if isinstance(spec.extra, dict) else spec.scene_type


def _record(i: int, spec, digest: str, chunk: int, result, wall_s: float, compiled: bool, *, dt: float,
            save_trajectory: bool, error: str | None = None) -> dict:
    rec = {"format": RESULT_FORMAT, "index": i, "digest": digest, "chunk": chunk,
           "scene_type": _scene_label(spec), "problem_type": spec.problem_type, "compiled": compiled,
           "error": error}
    if error is not None or result is None:
        rec.update({k: False for k in _CHECK_KEYS if k not in ("first_collision", "num_checked_configurations")})
        rec.update(first_collision=None, num_checked_configurations=0, finite=False, plan_time_s=None)
        return _jsonable(rec)
    traj = np.asarray(result.trajectory, np.float64)
    rec.update(_plan_fields(result))
    rec.update(score_trajectory(spec, traj, dt=dt))
    rec["plan_time_s"] = float(rec["timings"].get("total", wall_s))
    if save_trajectory:
        rec["trajectory"] = traj
    return _jsonable(rec)


# ----------------------------------------------------------------------------- chunk files


def chunk_path(out_dir, c: int) -> pathlib.Path:
    """out_dir/results_XXXX.jsonl of chunk c."""
    return pathlib.Path(out_dir) / f"results_{c:04d}.jsonl"


def _atomic_write_text(path: pathlib.Path, text: str) -> None:
    """Write text to path through a temporary file and os.replace (never torn): io's writer."""
    from socdiff_jax.scene import io

    io.atomic_write(path, lambda f: f.write(text))


def _jsonl(records: Sequence[dict]) -> str:
    """Records as compact JSON Lines (the text of a chunk file and of the packed file)."""
    return "".join(json.dumps(r, separators=(",", ":")) + "\n" for r in records)


def _parse_jsonl(text: str) -> list[dict] | None:
    """Result records of JSON Lines text, or None if a line is not JSON or not a result record."""
    try:
        recs = [json.loads(line) for line in text.splitlines() if line.strip()]
    except json.JSONDecodeError:
        return None
    return None if any(r.get("format") != RESULT_FORMAT for r in recs) else recs


def write_chunk(out_dir, c: int, records: Sequence[dict]) -> pathlib.Path:
    """Write one chunk's records as JSON Lines, atomically."""
    path = chunk_path(out_dir, c)
    _atomic_write_text(path, _jsonl(records))
    return path


def read_chunk(path, expected: Sequence[tuple[int, str]] | None = None) -> list[dict] | None:
    """Records of a chunk file, or None if unreadable or not matching expected (index, digest) pairs."""
    try:
        recs = _parse_jsonl(pathlib.Path(path).read_text())
    except OSError:
        return None
    if recs is None:
        return None
    if expected is not None and [(r.get("index"), r.get("digest")) for r in recs] != list(expected):
        return None
    return recs


#: The file `pack_results` writes: every finished chunk's records, gzipped JSON Lines in chunk order.
PACKED_NAME = "results_packed.jsonl.gz"


def read_packed(out_dir) -> dict[int, list[dict]]:
    """Records of out_dir's packed file by chunk, in file order ({} if it is absent or unreadable)."""
    path = pathlib.Path(out_dir) / PACKED_NAME
    if not path.is_file():
        return {}
    try:
        recs = _parse_jsonl(gzip.decompress(path.read_bytes()).decode())
    except (OSError, EOFError, UnicodeDecodeError):
        return {}
    if recs is None or any(not isinstance(r.get("chunk"), int) for r in recs):
        return {}
    out: dict[int, list[dict]] = {}
    for r in recs:
        out.setdefault(r["chunk"], []).append(r)
    return out


def _chunk_files(out_dir) -> dict[int, tuple[pathlib.Path, list[dict]]]:
    """Each readable, non-empty chunk file of out_dir: chunk -> (path, records)."""
    out = {}
    for p in sorted(pathlib.Path(out_dir).glob("results_[0-9]*.jsonl")):
        r = read_chunk(p)
        if r:
            out[int(p.stem.split("_")[1])] = (p, r)
    return out


def _chunk_records(out_dir, files=None, packed=None) -> dict[int, list[dict]]:
    """Every readable chunk's records: the packed file's, then each chunk file's (a chunk file wins). files, packed:
    `_chunk_files` / `read_packed` of out_dir when the caller has read them already."""
    files = _chunk_files(out_dir) if files is None else files
    packed = read_packed(out_dir) if packed is None else packed
    return {**packed, **{c: recs for c, (_, recs) in files.items()}}


def read_results(out_dir) -> list[dict]:
    """Every record of every readable chunk (chunk files and the packed file) in out_dir, by problem index."""
    return sorted((r for recs in _chunk_records(out_dir).values() for r in recs), key=lambda r: r["index"])


def pack_results(out_dir) -> dict:
    """Pack out_dir's chunk files (and an earlier packed file) into PACKED_NAME; remove the chunk files.

    The packed file is written atomically and read back before any chunk file is removed, so an
    interruption leaves the folder readable. Unreadable chunk files are left in place. Returns
    {"chunks": packed chunk count, "records": their record count, "removed": chunk files removed}.
    """
    out_dir = pathlib.Path(out_dir)
    files = _chunk_files(out_dir)
    chunks = _chunk_records(out_dir, files)
    if not chunks:
        return {"chunks": 0, "records": 0, "removed": 0}
    from socdiff_jax.scene import io

    blob = gzip.compress(_jsonl([r for c in sorted(chunks) for r in chunks[c]]).encode(), mtime=0)
    io.atomic_write(out_dir / PACKED_NAME, lambda f: f.write(blob), mode="wb")
    if read_packed(out_dir) != chunks:  # pragma: no cover - a disk that lies
        raise OSError(f"{out_dir / PACKED_NAME}: read-back differs from what was written; chunk files kept")
    for path, _ in files.values():
        path.unlink()
    return {"chunks": len(chunks), "records": sum(len(v) for v in chunks.values()), "removed": len(files)}


# ----------------------------------------------------------------------------- the run


#: Meta keys a resume need not match (the same set may sit at another path on another machine;
#: problem digests guard the content).
_UNCOMPARED_META = ("set_file",)


#: Planner settings a resume need not match: they change how the work runs, not what it computes (sharding
#: over devices, the obstacle padding bucket, the time-table shortcut, the cost kernel and how it sums, the loop
#: unroll; each is tested to give the same plans up to float summation order). Everything else is compared,
#: guidance.K included (meta's "k" as well).
_UNCOMPARED_PLANNER = ("shard_problems", "obstacle_bucket", "time_table", "costs.kernel", "costs.kernel_slice",
                       "costs.kernel_skip_dead",
                       "guidance.steps_per_iteration", "ik_device", "check_workers")


def config_record(cfg: Any, prefix: str = "") -> dict[str, Any]:
    """A configuration as flat JSON-ready fields: {"guidance.w": 0.1, "costs.guides.0.gid": ..., ...}.

    Dataclasses (flax structs included) and named tuples are walked field by field, other tuples and lists
    element by element unless all their items are plain values (then one list); arrays become lists; any other
    object its repr. run.json stores the planner's record under "planner", so that a resume is checked on every
    setting, not only on those its meta names (`_run_manifest_locked`)."""
    out: dict[str, Any] = {}
    plain = (bool, int, float, str, type(None), np.bool_, np.integer, np.floating)
    if dataclasses.is_dataclass(cfg) and not isinstance(cfg, type):
        items = [(f.name, getattr(cfg, f.name)) for f in dataclasses.fields(cfg)]
    elif isinstance(cfg, tuple) and hasattr(cfg, "_fields"):
        items = list(zip(cfg._fields, cfg))
    elif isinstance(cfg, (list, tuple)) and not all(isinstance(v, plain) for v in cfg):
        items = [(str(i), v) for i, v in enumerate(cfg)]
    else:
        if isinstance(cfg, (list, tuple, plain)):
            value = cfg
        elif hasattr(cfg, "shape") and hasattr(cfg, "dtype"):  # numpy or jax array
            value = np.asarray(cfg).tolist()
        else:
            value = repr(cfg)
        return {prefix.rstrip("."): _jsonable(value)}
    for name, v in items:
        out.update(config_record(v, f"{prefix}{name}."))
    return out


def _planner_records(planner) -> tuple[dict[str, Any] | None, dict[str, Any] | None]:
    """(record, how) of planner.cfg from one `config_record`, each JSON round-tripped (so it compares equal to a
    stored one): the record holds the compared fields (a resume is checked on them), `how` the uncompared ones
    (how it computed, not what: bucket, kernel, IK device, ...), which each call's entry in run.json's "calls"
    keeps. (None, None) for a planner without a dataclass cfg (a duck-typed planner: its resume is checked on
    meta alone)."""
    cfg = getattr(planner, "cfg", None)
    if cfg is None or not dataclasses.is_dataclass(cfg):
        return None, None
    fields = config_record(cfg)
    record = {k: v for k, v in fields.items() if k not in _UNCOMPARED_PLANNER}
    how = {k: v for k, v in fields.items() if k in _UNCOMPARED_PLANNER}
    count = getattr(planner, "check_workers_count", None)
    if callable(count):  # "auto" resolved on this machine
        how["check_workers_used"] = int(count())
    return json.loads(json.dumps(record)), json.loads(json.dumps(how))


def _planner_differences(have: dict, want: dict) -> list[str]:
    """The fields stored in both records whose values differ ("name: stored -> now"). A field only one side
    has is not compared: folders written before the record existed, or before a field was added, still resume."""
    return [f"{k}: {have[k]!r} -> {want[k]!r}" for k in sorted(set(have) & set(want)) if have[k] != want[k]]


#: The `device_info` fields each call appends to run.json's "calls" (which machine planned into the folder).
_CALL_FIELDS = ("date", "machine", "card", "device", "commit")


@contextlib.contextmanager
def _folder_lock(out_dir: pathlib.Path):
    """Hold an exclusive advisory lock (flock) on out_dir/.run.lock: processes sharing a folder (`--worker I/N`)
    read-modify-write run.json one at a time. The lock file stays; it holds nothing."""
    with open(out_dir / ".run.lock", "a") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def _run_manifest(out_dir: pathlib.Path, chunk: int, meta: dict, resume: bool,
                  planner_record: dict | None = None, how: dict | None = None) -> None:
    """Check a resume against run.json's chunk, meta and planner record, then write run.json with this call added
    to its "calls" (not compared: a folder may be resumed on another machine). Workers sharing a folder hold a lock
    on it while they read and rewrite run.json, so every worker's entry survives."""
    with _folder_lock(out_dir):
        _run_manifest_locked(out_dir, chunk, meta, resume, planner_record, how)


def _run_manifest_locked(out_dir: pathlib.Path, chunk: int, meta: dict, resume: bool,
                         planner_record: dict | None = None, how: dict | None = None) -> None:
    path = out_dir / "run.json"
    want = {"format": RUN_FORMAT, "chunk": chunk,
            "meta": _jsonable({k: v for k, v in meta.items() if k not in _UNCOMPARED_META})}
    have = None
    if resume and path.is_file():
        try:
            have = json.loads(path.read_text())
        except json.JSONDecodeError:
            have = None
        if have is not None and (have.get("chunk"), have.get("meta")) != (want["chunk"], want["meta"]):
            raise ValueError(
                f"{path}: this folder holds a run with chunk={have.get('chunk')} and settings {have.get('meta')}; "
                f"resuming it with chunk={chunk} and {want['meta']} would mix runs: use another --out or no resume")
        stored = (have or {}).get("planner")
        if isinstance(stored, dict) and planner_record is not None:
            diff = _planner_differences(stored, planner_record)
            if diff:
                raise ValueError(f"{path}: this folder holds a run of another planner setting ({'; '.join(diff)}); "
                                 "resuming it would mix runs: use another --out or no resume")
    if planner_record is not None:
        # keep fields an older call stored that this planner no longer has (a later call still compares them)
        want["planner"] = {**((have or {}).get("planner") or {}), **planner_record}
    elif have is not None and isinstance(have.get("planner"), dict):
        want["planner"] = have["planner"]
    info = device_info()
    call = {k: info[k] for k in _CALL_FIELDS}
    if how:
        call["how"] = how
    want["calls"] = list((have or {}).get("calls", [])) + [call]
    _atomic_write_text(path, json.dumps(want, indent=1) + "\n")


def folder_cards(out_dir) -> list[str]:
    """The distinct cards (device_info's "card") of every call run.json records for an evaluation folder, in the
    order they first planned into it; [] without a readable run.json (`provenance.run_calls`)."""
    from socdiff_jax.provenance import run_calls

    return list(dict.fromkeys(str(c.get("card", "unknown")) for c in run_calls(out_dir)))


def _clear(out_dir: pathlib.Path) -> None:
    for p in list(out_dir.glob("results_[0-9]*.jsonl")) + [out_dir / n for n in (PACKED_NAME, "summary.json",
                                                                                   "summary.md")]:
        if p.exists():
            p.unlink()


def _warn_batch(c: int, exc: Exception, halves: bool) -> None:
    """Say that chunk c's batch failed; unless it goes to halves (`_halves`: then `_plan_after_failure` says the
    batch size it takes), that its problems are planned one by one."""
    import warnings

    then = "" if halves else "; planning its problems one by one"
    warnings.warn(f"evaluate: plan_batch failed on chunk {c} ({type(exc).__name__}: {exc}){then}", stacklevel=3)


def _out_of_memory(exc: Exception) -> bool:
    """Whether a failed plan_batch ran out of device memory (XLA's RESOURCE_EXHAUSTED), not on a bad problem."""
    text = f"{type(exc).__name__}: {exc}"
    return "RESOURCE_EXHAUSTED" in text or "out of memory" in text.lower()


def _halves(planner, exc: Exception, P: int, n: int) -> bool:
    """Whether `_plan_after_failure` plans a chunk of n problems whose batch of P failed with exc in batches of P // 2
    (out of device memory, P // 2 >= 2, more than one problem, a planner with plan_batch), not one by one."""
    return _out_of_memory(exc) and P // 2 >= 2 and n > 1 and hasattr(planner, "plan_batch")


def _one_by_one(planner, specs: list, key_c) -> tuple[list, list]:
    """plan() each problem with key fold_in(key_c, j) -> (results or None each, errors each)."""
    import jax

    results: list = [None] * len(specs)
    errors: list = [None] * len(specs)
    for j, s in enumerate(specs):
        try:
            results[j] = planner.plan(s, jax.random.fold_in(key_c, j))
        except Exception as exc:  # noqa: BLE001  (recorded per problem, the run goes on)
            errors[j] = f"{type(exc).__name__}: {exc}"
    return results, errors


def _plan_after_failure(planner, specs: list, key_c, P: int, exc: Exception, c: int) -> tuple[list, list]:
    """A chunk whose plan_batch(P) failed -> (results or None each, errors each).

    Out of device memory with P // 2 >= 2, it is planned in batches of P // 2 (each padded to that size: one
    compiled shape; keys fold_in(fold_in(key_c, P + offset), P // 2)), halving again where a half runs out too,
    instead of one problem at a time (session 27: the oriented costs at P = 16 ran out on two chunks of each
    process, which then went one problem at a time). Any other failure (a bad problem spoils its batch) plans
    them one by one, as before."""
    import warnings

    import jax

    half = P // 2
    if not _halves(planner, exc, P, len(specs)):
        return _one_by_one(planner, specs, key_c)
    warnings.warn(f"evaluate: chunk {c} ran out of device memory at {P} problems a batch; planning it in batches "
                  f"of {half}", stacklevel=3)
    results: list = [None] * len(specs)
    errors: list = [None] * len(specs)
    for off in range(0, len(specs), half):
        part = specs[off:off + half]
        key_part = jax.random.fold_in(jax.random.fold_in(key_c, P + off), half)
        try:
            got, err = list(planner.plan_batch(part + [part[-1]] * (half - len(part)), key_part))[: len(part)], None
        except Exception as exc2:  # noqa: BLE001  (halved again, or one by one)
            got, err = _plan_after_failure(planner, part, key_part, half, exc2, c)
        results[off:off + len(part)] = got
        errors[off:off + len(part)] = err if err is not None else [None] * len(part)
    return results, errors


def _plan_chunk(planner, specs: list, key, c: int, P: int, pad: bool, failed: Exception | None = None):
    """Plan one chunk -> (results or None each, errors each, wall seconds, compiled flag). `failed`: the exception
    of a plan_batch of this chunk that already failed (evaluate's pipelined path), so go straight to the fallback."""
    import jax

    key_c = jax.random.fold_in(key, c)
    traces0 = getattr(planner, "trace_count", None)
    t0 = time.perf_counter()
    results: list = [None] * len(specs)
    errors: list = [None] * len(specs)
    if failed is not None:
        results, errors = _plan_after_failure(planner, specs, key_c, P, failed, c)
    elif hasattr(planner, "plan_batch") and P > 1:
        # pad a short last chunk with copies so plan_batch keeps one compiled shape (P)
        batch = specs + [specs[-1]] * (P - len(specs)) if pad else specs
        try:
            results = list(planner.plan_batch(batch, key_c))[: len(specs)]
        except Exception as exc:  # noqa: BLE001  (out of memory: halves; a bad problem spoils the batch: one by one)
            _warn_batch(c, exc, _halves(planner, exc, P, len(specs)))
            results, errors = _plan_after_failure(planner, specs, key_c, P, exc, c)
    else:
        results, errors = _one_by_one(planner, specs, key_c)
    wall = time.perf_counter() - t0
    traces1 = getattr(planner, "trace_count", None)
    compiled = traces0 is not None and traces1 is not None and traces1 > traces0
    return results, errors, wall, compiled


def bucket_order(problems: Sequence, multiple: int) -> list[int]:
    """Problem indices sorted (stably) by the obstacle bucket of each scene (`costs.bucket_size`).

    A chunk's chain runs every member at the largest member's bucket, so chunks of like-sized
    scenes waste less; the order is a pure function of the problems, so a resume sees the same chunks.
    """
    from socdiff_jax.costs import bucket_size

    keys = [bucket_size(p.num_cuboids + p.num_cylinders, multiple) for p in problems]
    return sorted(range(len(problems)), key=lambda i: (keys[i], i))


def interleaved_order(total: int) -> list[int]:
    """range(total) in bit-reversed (van der Corput) order: every prefix of 2^k indices is evenly
    spaced over the set (stride total / 2^k), so a run stopped early has scored a spread sample of
    a family-ordered set, not its first families."""
    bits = max(1, (total - 1).bit_length())
    return sorted(range(total), key=lambda i: int(format(i, f"0{bits}b")[::-1], 2))


def evaluation_order(problems: Sequence, order_bucket: int = 0, interleave: bool = False, block_chunks: int = 8,
                     chunk: int = 1) -> list[int]:
    """The order `evaluate` plans the problems in (a pure function of them, so resumes match).

    order_bucket alone: `bucket_order`. interleave alone: `interleaved_order`. Both: the interleaved
    order cut into blocks of block_chunks * chunk problems, each block sorted (stably) by bucket, so
    chunks are mostly one bucket and every block boundary is still a spread prefix.
    """
    N = len(problems)
    if not interleave:
        return bucket_order(problems, order_bucket) if order_bucket else list(range(N))
    order = interleaved_order(N)
    if not order_bucket:
        return order
    from socdiff_jax.costs import bucket_size

    keys = {i: bucket_size(problems[i].num_cuboids + problems[i].num_cylinders, order_bucket) for i in order}
    size = max(1, block_chunks * chunk)
    out: list[int] = []
    for b in range(0, N, size):
        block = order[b: b + size]
        out += sorted(block, key=lambda i: keys[i])  # stable: interleaved order within a bucket
    return out


def parse_worker(value: str) -> tuple[int, int]:
    """"I/N" -> (I, N), the `worker` of `evaluate`; ValueError unless 0 <= I < N."""
    try:
        i, n = (int(x) for x in value.split("/"))
    except ValueError:
        i, n = -1, 0
    if n < 1 or not 0 <= i < n:
        raise ValueError(f"worker must be I/N with 0 <= I < N, got {value!r}")
    return i, n


def _refuse_other_problems(out_dir: pathlib.Path, digests: Sequence[str], packed: dict[int, list[dict]]) -> None:
    """Refuse a resume whose problem list is not the folder's: a record whose index names another problem now
    (another test set, or another n of a spread selection) sits in a chunk that would be planned again and its file
    overwritten, so its records would be lost. In session 28 a call planning the v2_overlap10 problems into a v2 folder
    planned over its chunks 0-3 that way (a copy taken before saved them): run.json's meta names the set ("global"),
    not its file. Records that merely miss (a chunk a re-plan thinned out) are planned again as before; indices past
    the list are left alone."""
    recs = [r for c, chunk in sorted(_chunk_records(out_dir, packed=packed).items()) for r in chunk]
    other = [r for r in recs if isinstance(r.get("index"), int) and 0 <= r["index"] < len(digests)
             and r.get("digest") != digests[r["index"]]]
    if other:
        r = other[0]
        raise ValueError(
            f"{out_dir}: {len(other)} of its {len(recs)} records are of other problems than those given (problem "
            f"{r['index']} has digest {r.get('digest')!r} there, {digests[r['index']]!r} now): another test set or "
            "selection? Resuming would plan over them; use another --out, or no resume to start the folder again")


def evaluate(problems: Sequence, planner, key, out_dir, *, chunk: int = 8, resume: bool = True,
             progress: bool = True, time_limit: float | None = None, dt: float = metrics_lib.DT,
             save_trajectories: bool = False, meta: dict | None = None, pad_last_chunk: bool = True,
             order_bucket: int = 0, interleave: bool = False, worker: tuple[int, int] | None = None) -> dict:
    """Plan, check and score every problem in chunks of P; write chunk files, summary.json and summary.md.

    Args:
      problems: list of ProblemSpec (N of them).
      planner: has .plan(spec, key) -> PlanResult, and optionally .plan_batch(specs, key) (used when P > 1).
      key: jax PRNG key; chunk c uses fold_in(key, c).
      out_dir: evaluation folder (created); an existing one is resumed when resume is True.
      chunk: P, problems per chunk.
      resume: reuse finished chunk files (else clear the folder's results first).
      progress: tqdm bar over problems.
      time_limit: seconds; stop before a chunk that would end past it (at least one chunk runs).
      dt: seconds between waypoints (SPARC).
      save_trajectories: keep chosen trajectories in the records.
      meta: run settings stored in run.json and summary.json (a resume must match them).
      pad_last_chunk: pad a short last chunk to P for plan_batch (one compiled shape).
      order_bucket: if > 0, chunk the problems in order of their obstacle bucket of this size
        (`bucket_order`; records keep each problem's index); 0 keeps the given order.
      interleave: plan in `interleaved_order`, so a stopped run's records are a spread sample of
        the set (with order_bucket, sorted by bucket within blocks of 8 chunks: `evaluation_order`).
      worker: (i, n): this is worker i of n processes sharing out_dir (e.g. n planners on one GPU);
        it plans only chunks c with c % n == i, so the n of them move through the evaluation order
        side by side and a stopped run is still a spread prefix. Each record then says
        "worker": [i, n] (its plan times were taken beside n - 1 others: throughput, not latency).
        The summary counts every worker's records found in out_dir when this one ends.
    Returns:
      the summary dict (also in out_dir/summary.json); "complete" says whether every chunk is done.
    """
    import jax

    if chunk < 1:
        raise ValueError(f"evaluate: chunk must be >= 1, got {chunk}")
    wi, wn = (0, 1) if worker is None else (int(worker[0]), int(worker[1]))
    if wn < 1 or not 0 <= wi < wn:
        raise ValueError(f"evaluate: worker must be (i, n) with 0 <= i < n, got {worker!r}")
    t_start = time.perf_counter()
    out_dir = pathlib.Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    for p in out_dir.glob(".results_*.tmp"):  # a killed writer's leftovers; never read as results
        if wn == 1 or time.time() - p.stat().st_mtime > 3600:  # another worker's may be in flight
            p.unlink(missing_ok=True)
    if not resume:
        _clear(out_dir)
    meta = dict(meta or {})
    if order_bucket:
        meta.setdefault("order_bucket", int(order_bucket))  # a resume must chunk the same way
    if interleave:
        meta.setdefault("interleave", True)
    # The guidance step's space, when it is not the model-space default: a run of one reading then never resumes a
    # folder of the other (the committed `dynamic` folders, written before the field existed, read as "model").
    step_space = getattr(getattr(getattr(planner, "cfg", None), "guidance", None), "step_space", "model")
    if step_space != "model":
        meta.setdefault("step_space", step_space)
    _run_manifest(out_dir, chunk, meta, resume, *_planner_records(planner))
    N = len(problems)
    digests = [problem_digest(s) for s in problems]
    n_chunks = (N + chunk - 1) // chunk
    order = evaluation_order(problems, order_bucket, interleave, chunk=chunk)
    ranges = [order[c * chunk: min(N, (c + 1) * chunk)] for c in range(n_chunks)]
    packed = read_packed(out_dir) if resume else {}
    if resume:
        _refuse_other_problems(out_dir, digests, packed)

    def _finished(c, r) -> bool:  # its chunk file matches; with no chunk file, its packed records match
        want = [(i, digests[i]) for i in r]
        path = chunk_path(out_dir, c)
        if path.exists():  # read_results prefers a chunk file over the packed copy, so judge by it
            return read_chunk(path, want) is not None
        return [(x.get("index"), x.get("digest")) for x in packed.get(c, ())] == want

    done = [resume and _finished(c, r) for c, r in enumerate(ranges)]
    mine = [c % wn == wi for c in range(n_chunks)]
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=N, initial=sum(len(r) for c, r in enumerate(ranges) if done[c]), unit="problem",
                   desc="evaluate")
    last_chunk_s, ran, stopped = 0.0, 0, False
    pipelined = chunk > 1 and hasattr(planner, "launch_batch") and hasattr(planner, "finish_batch")

    def _store(c, r, specs, results, errors, wall, compiled):
        recs = [_record(i, s, digests[i], c, res, wall / len(specs), compiled, dt=dt,
                        save_trajectory=save_trajectories, error=err)
                for i, s, res, err in zip(r, specs, results, errors)]
        if wn > 1:
            for rec in recs:
                rec["worker"] = [wi, wn]
        write_chunk(out_dir, c, recs)
        done[c] = True
        if bar is not None:
            bar.update(len(specs))

    try:
        if not pipelined:
            for c, r in enumerate(ranges):
                if done[c] or not mine[c]:
                    continue
                elapsed = time.perf_counter() - t_start
                if time_limit is not None and ran > 0 and elapsed + last_chunk_s > time_limit:
                    stopped = True
                    break
                tc = time.perf_counter()
                specs = [problems[i] for i in r]
                results, errors, wall, compiled = _plan_chunk(planner, specs, key, c, chunk, pad_last_chunk)
                _store(c, r, specs, results, errors, wall, compiled)
                ran += 1
                last_chunk_s = time.perf_counter() - tc
        else:
            # Two chunks in flight: chunk c+1's chain is dispatched (asynchronously) before chunk
            # c's mesh checks run on the host, so the device never waits for the CPU check.
            pending = None  # (c, r, specs, handle, compiled)
            t_prev = time.perf_counter()
            todo = [c for c in range(n_chunks) if not done[c] and mine[c]]
            # every chunk's key folded now, before any chain is dispatched: folded later on the device, a chunk's
            # key would queue behind the chain still running there, and a planner that derives its IK keys on
            # the host's CPU (PlannerConfig.ik_device="cpu") would wait for that chain (NOTES row 28)
            chunk_keys = jax.block_until_ready({c: jax.random.fold_in(key, c) for c in todo})
            for pos in range(len(todo) + 1):
                nxt = None
                if pos < len(todo):
                    c = todo[pos]
                    elapsed = time.perf_counter() - t_start
                    if time_limit is not None and ran > 0 and elapsed + last_chunk_s > time_limit:
                        stopped = True
                    else:
                        r = ranges[c]
                        specs = [problems[i] for i in r]
                        batch = specs + [specs[-1]] * (chunk - len(specs)) if pad_last_chunk else specs
                        traces0 = getattr(planner, "trace_count", None)
                        try:
                            handle = planner.launch_batch(batch, chunk_keys[c])
                        except Exception as exc:  # noqa: BLE001  (planned after the failure below, errors recorded)
                            _warn_batch(c, exc, _halves(planner, exc, chunk, len(specs)))
                            handle = exc
                        traces1 = getattr(planner, "trace_count", None)
                        nxt = (c, r, specs, handle, traces0 is not None and traces1 is not None and traces1 > traces0)
                if pending is not None:
                    pc, pr, pspecs, phandle, pcompiled = pending
                    results, failed = None, phandle if isinstance(phandle, Exception) else None
                    if failed is None:
                        try:
                            results = list(planner.finish_batch(phandle))[: len(pspecs)]
                            errors = [None] * len(pspecs)
                        except Exception as exc:  # noqa: BLE001
                            _warn_batch(pc, exc, _halves(planner, exc, chunk, len(pspecs)))
                            failed = exc
                    if results is None:  # in halves if it ran out of memory, else one by one
                        results, errors, _, _ = _plan_chunk(planner, pspecs, key, pc, chunk, False, failed=failed)
                    now = time.perf_counter()
                    # steady-state wall time of a chunk: between consecutive finishes
                    _store(pc, pr, pspecs, results, errors, now - t_prev, pcompiled)
                    last_chunk_s, t_prev = now - t_prev, now
                    ran += 1
                pending = nxt
                if nxt is None and pos < len(todo):
                    break
    finally:
        if bar is not None:
            bar.close()
    if wn > 1:  # the other workers' chunks: whatever they have written by now
        done = [done[c] or _finished(c, r) for c, r in enumerate(ranges)]
    records = [rec for rec in read_results(out_dir) if rec["index"] < N and rec["digest"] == digests[rec["index"]]]
    summary = summarize(records, total=N, meta=meta)
    cards = folder_cards(out_dir)
    if len(cards) > 1:  # resumed on other cards: its plan times mix them
        summary["cards"] = cards
    summary["complete"] = bool(all(done))
    summary["stopped_by_time_limit"] = stopped
    summary["chunk"] = chunk
    summary["chunks_done"] = int(sum(done))
    summary["chunks_total"] = n_chunks
    summary["elapsed_s_this_call"] = time.perf_counter() - t_start
    if wn > 1:
        summary["workers"] = wn
    write_summary(out_dir, summary)
    return summary


# ----------------------------------------------------------------------------- aggregation


def _pct(flags) -> float | None:
    flags = list(flags)
    return 100.0 * sum(bool(f) for f in flags) / len(flags) if flags else None


def _vals(records, key) -> np.ndarray:
    return np.array([r[key] for r in records if r.get(key) is not None], np.float64)


def _stats(x: np.ndarray, *, percentile: bool = False) -> dict:
    if x.size == 0:
        out = {"n": 0, "mean": None, "median": None, "std": None}
        if percentile:
            out[f"p{TIME_PERCENTILE}"] = None
        return out
    out = {"n": int(x.size), "mean": float(np.mean(x)), "median": float(np.median(x)), "std": float(np.std(x))}
    if percentile:
        out[f"p{TIME_PERCENTILE}"] = float(np.percentile(x, TIME_PERCENTILE))  # numpy's linear interpolation
    return out


def aggregate(records: Sequence[dict]) -> dict:
    """Group numbers of per-problem records (percentages in %, lengths in m / rad, times in s).

    Success and within-threshold rates count problems whose planner raised as failures (n = all);
    collision rates, SPARC, lengths and errors are over the problems that produced a trajectory.
    Plan times skip problems of chunks during which the planner compiled (trace_count grew).
    """
    recs = list(records)
    ok = [r for r in recs if r.get("error") is None]
    succ = [r for r in recs if r.get("success_mpinets")]
    timed = [r for r in ok if not r.get("compiled")]
    steps = _vals(ok, "start_step")
    return {
        "n": len(recs),
        "errors": len(recs) - len(ok),
        "success_paper_pct": _pct(r.get("success_paper") for r in recs),
        "success_mpinets_pct": _pct(r.get("success_mpinets") for r in recs),
        # the same criteria with collisions at the waypoints only (M-pi-nets' literal rule), over the records
        # that carry them (written since session 22; None for older folders), on the planner's same choice
        **{f"{k}_pct": _pct(r[k] for r in recs if k in r) for k in ("success_paper_waypoints",
                                                                     "success_mpinets_waypoints")},
        "waypoints_verdict_n": sum(1 for r in recs if "success_paper_waypoints" in r),
        "planner_success_pct": _pct(r.get("planner_success") for r in recs),
        # PlannerConfig.retry_w: problems planned more than once, and those a retry solved (None before the field)
        "retried_pct": _pct(r["attempts"] > 1 for r in ok if "attempts" in r),
        "solved_by_retry_pct": _pct(r["attempts"] > 1 and bool(r.get("planner_success")) for r in ok if "attempts" in r),
        "within_1cm_pct": _pct(r.get("within_1cm") for r in recs),
        "within_5cm_pct": _pct(r.get("within_5cm") for r in recs),
        "within_15deg_pct": _pct(r.get("within_15deg") for r in recs),
        "within_30deg_pct": _pct(r.get("within_30deg") for r in recs),
        "env_collision_pct": _pct(not r.get("collision_free") for r in ok),
        "self_collision_pct": _pct(not r.get("self_collision_free") for r in ok),
        "joint_limit_violation_pct": _pct(not r.get("within_joint_limits") for r in ok),
        "in_target_volume_pct": _pct(r.get("in_target_volume") for r in ok),
        "mpinets_is_smooth_pct": _pct(r.get("mpinets_is_smooth") for r in ok),
        "ik_failure_pct": _pct(r.get("goal_from_ik") and not r.get("ik_ok") for r in ok),
        "sparc_joint": _stats(_vals(ok, "sparc_joint")),
        "sparc_ee": _stats(_vals(ok, "sparc_ee")),
        "position_error_m": _stats(_vals(ok, "position_error_m")),
        "orientation_error_deg": _stats(_vals(ok, "orientation_error_deg")),
        "ee_path_length_m": _stats(_vals(ok, "ee_path_length_m")),
        "ee_path_length_m_successes": _stats(_vals(succ, "ee_path_length_m")),
        "ee_orientation_path_length_deg_successes": _stats(_vals(succ, "ee_orientation_path_length_deg")),
        "joint_path_length_rad": _stats(_vals(ok, "joint_path_length_rad")),
        "plan_time_s": {**_stats(_vals(timed, "plan_time_s"), percentile=True),
                        "excluded_compiling": len(ok) - len(timed)},
        "start_step": {**_stats(steps),
                       "min": float(steps.min()) if steps.size else None,
                       "max": float(steps.max()) if steps.size else None,
                       "never_pct": _pct(steps == 0) if steps.size else None,
                       # U_t stayed at 1 down to the start: the start is the EMA's warm-up, not a peak
                       "warmup_pct": _pct(r["start_is_warmup"] for r in ok if r.get("start_is_warmup") is not None)},
    }


def _groups(records, key) -> dict:
    out: dict = {}
    for r in records:
        out.setdefault(r.get(key), []).append(r)
    return {k: aggregate(v) for k, v in sorted(out.items(), key=lambda kv: str(kv[0]))}


def device_info() -> dict:
    """socdiff_jax.provenance (machine, date, commit, versions) + device (platform x count) + card (the accelerator's
    device_kind; on a CPU provenance's, the processor's name, since JAX's device_kind there is just "cpu")."""
    import jax

    from socdiff_jax import provenance

    devs = jax.devices()
    info = provenance.provenance()
    info["device"] = f"{devs[0].platform} x{len(devs)}"
    if devs[0].platform != "cpu":
        info["card"] = devs[0].device_kind
    info["cpu"] = provenance.cpu_name()
    return info


def summarize(records: Sequence[dict], *, total: int | None = None, meta: dict | None = None) -> dict:
    """The summary dict: overall, by_scene_type, by_problem_type, plus device / date / commit."""
    recs = sorted(records, key=lambda r: r["index"])
    return _jsonable({
        "format": SUMMARY_FORMAT,
        **device_info(),
        "meta": meta or {},
        "problems_done": len(recs),
        "problems_total": len(recs) if total is None else total,
        "overall": aggregate(recs),
        "by_scene_type": _groups(recs, "scene_type"),
        "by_problem_type": _groups(recs, "problem_type"),
    })


# ----------------------------------------------------------------------------- reports


def _f(x, nd=2) -> str:
    return "-" if x is None else f"{x:.{nd}f}"


_TABLE_COLS = (
    ("n", lambda g: str(g["n"])),
    ("success paper %", lambda g: _f(g["success_paper_pct"])),
    ("success M-pi-nets %", lambda g: _f(g["success_mpinets_pct"])),
    ("1 cm %", lambda g: _f(g["within_1cm_pct"])),
    ("5 cm %", lambda g: _f(g["within_5cm_pct"])),
    ("15 deg %", lambda g: _f(g["within_15deg_pct"])),
    ("30 deg %", lambda g: _f(g["within_30deg_pct"])),
    ("env coll. %", lambda g: _f(g["env_collision_pct"])),
    ("self coll. %", lambda g: _f(g["self_collision_pct"])),
    ("SPARC joint", lambda g: _f(g["sparc_joint"]["mean"])),
    ("SPARC EE", lambda g: _f(g["sparc_ee"]["mean"])),
    ("EE path m", lambda g: _f(g["ee_path_length_m"]["mean"], 3)),
    ("plan s mean", lambda g: _f(g["plan_time_s"]["mean"], 3)),
    ("plan s median", lambda g: _f(g["plan_time_s"]["median"], 3)),
    (f"plan s p{TIME_PERCENTILE}", lambda g: _f(g["plan_time_s"][f"p{TIME_PERCENTILE}"], 3)),
    ("start step mean", lambda g: _f(g["start_step"]["mean"], 1)),
)


def markdown_table(rows: Sequence[tuple[str, dict]]) -> str:
    """Markdown table, one row per (label, aggregate dict)."""
    head = "| group | " + " | ".join(c for c, _ in _TABLE_COLS) + " |"
    sep = "|---|" + "---|" * len(_TABLE_COLS)
    body = ["| " + label + " | " + " | ".join(fn(g) for _, fn in _TABLE_COLS) + " |" for label, g in rows]
    return "\n".join([head, sep, *body])


def _waypoint_line(o: dict) -> list[str]:
    """The criteria read with collisions at the waypoints only (M-pi-nets' rule), when records carry them."""
    n = o.get("waypoints_verdict_n") or 0
    if not n:
        return []
    return [(f"- collisions at the waypoints only (M-pi-nets' literal rule; the columns check the segments between"
             f" them too), over {n} records: success paper {_f(o['success_paper_waypoints_pct'])}%, success"
             f" M-pi-nets {_f(o['success_mpinets_waypoints_pct'])}% (the planner's same choice of candidate).")]


def summary_markdown(summary: dict) -> str:
    """summary.md text: header lines and the overall / per scene / per problem-type tables."""
    m = summary.get("meta", {})
    lines = [
        f"# Evaluation: {m.get('set', '?')}",
        "",
        f"- problems: {summary['problems_done']} of {summary['problems_total']}"
        + ("" if summary.get("complete", True) else " (INCOMPLETE: rerun to resume)"),
        f"- device: {summary['device']}, card: {summary['card']}; {summary['cpu']}",
        *([(f"- cards: this folder's calls planned on {', '.join(summary['cards'])} (run.json's \"calls\"), so its"
            " plan times mix them: compare times within one card only")] if summary.get("cards") else []),
        f"- date: {summary['date']}; commit: {summary['commit']}",
        f"- settings: {json.dumps(m, sort_keys=True)}"
        + (f" (the variant {m['variant']!r} sets the guidance: start / on / mode here are the command's unused"
           " defaults; run.json's \"planner\" holds every field the planner ran with)" if m.get("variant") else ""),
        ("- success paper = no env / self collision (mesh check); success M-pi-nets = that and joint limits,"
         " < 1 cm, < 15 deg, in target volume, outside negative volumes. Plan times exclude chunks that compiled"
         f" ({summary['overall']['plan_time_s']['excluded_compiling']} problems). Plan time = the planner's"
         " timings['total']"
         + (f"; with P = {summary.get('chunk')} problems per plan_batch call the chain time is shared by P"
            " (throughput, not single-problem latency: use --chunk 1 for latency)."
            if summary.get("chunk", 1) != 1 else " of one problem planned alone (chunks of 1: single-problem latency).")),
        *_waypoint_line(summary["overall"]),
        "",
        "## Overall",
        "",
        markdown_table([("all", summary["overall"])]),
        "",
        "## By scene type",
        "",
        markdown_table(list(summary["by_scene_type"].items())),
        "",
        "## By problem type",
        "",
        markdown_table(list(summary["by_problem_type"].items())),
        "",
    ]
    return "\n".join(lines)


def write_summary(out_dir, summary: dict) -> None:
    """Write summary.json and summary.md atomically."""
    out_dir = pathlib.Path(out_dir)
    _atomic_write_text(out_dir / "summary.json", json.dumps(summary, indent=1) + "\n")
    _atomic_write_text(out_dir / "summary.md", summary_markdown(summary))


def print_table(summary: dict) -> str:
    """A readable plain-text summary (the Markdown tables) for the terminal."""
    return summary_markdown(summary)
