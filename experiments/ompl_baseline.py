"""OMPL planners as a classical baseline on our test problems: solve rate and time on one CPU core.

Usage: python experiments/ompl_baseline.py --set data/testsets/v1/global.h5 --n 60
           [--planners rrtconnect,bitstar] [--budget 1.0] [--out experiments/results/ompl_baseline]

Each problem gets what our planner gets: the start and the goal POSE. The goal pose goes through
the same IK (`robot.ik.solve_ik_jit`, 64 seeds, successful distinct solutions, mesh-collision-free)
and every surviving solution is an OMPL goal state. The path is then made a 50-waypoint trajectory
exactly as our global expert makes one (`data.global_expert.plan_global`: OMPL with the sphere /
mesh validity, shortcutting, spline time parameterisation), and scored by the same final check and
metrics as `socdiff evaluate` (`evaluate.score_trajectory`). The budget is OMPL's planning time;
the reported time is the whole pipeline (IK + planning + smoothing), one process on one core
(JAX and numba are limited to one thread). Results: <out>/<set>_<planner>_<budget>s.json.
"""
from __future__ import annotations

import argparse
import gzip
import json
import os
import pathlib
import sys
import time

os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1")
os.environ.setdefault("NUMBA_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from socdiff_jax import evaluate as ev  # noqa: E402
from socdiff_jax import provenance, transforms  # noqa: E402

RESULTS = pathlib.Path(__file__).parent / "results" / "ompl_baseline"


def ik_goals(robot, spec, key, checker) -> np.ndarray:
    """Mesh-collision-free, distinct IK solutions (G, 7) of the goal pose (G may be 0)."""
    from socdiff_jax.robot import ik

    R = transforms.quat_to_rotmat(jnp.asarray(spec.goal_quat_wxyz))
    T = transforms.make_transform(R, jnp.asarray(spec.goal_position))
    res = ik.solve_ik_jit(robot, T, key, num_seeds=64)
    q = np.asarray(res.q, np.float64)
    ok = np.asarray(res.success & res.distinct)
    if not ok.any():
        return np.zeros((0, 7))
    q = q[ok]
    return q[checker.configs_valid(q)]


def run(set_path, n: int, planner: str, budget: float, out_dir, seed: int = 0, gz: bool = False) -> dict:
    from socdiff_jax.data import generate as gen
    from socdiff_jax.data import global_expert
    from socdiff_jax.robot.kinematics import load_robot

    specs = ev.load_problems(set_path, n, select="spread")
    robot = load_robot()
    cfg = global_expert.GlobalExpertConfig(planner=planner, time_limit=budget)
    # warm-up (untimed): JAX compiles the IK and numba the sphere checks on first use
    warm = gen._ScenePy(specs[0].replace(goal_q=None), mesh_resolution=0.05)
    g = ik_goals(robot, specs[0], jax.random.PRNGKey(0), warm.mesh)
    if len(g):
        global_expert.plan_global(warm.start, g, warm.is_valid, motion_valid=warm.motion_valid,
                                  shortcut_valid=warm.shortcut_valid, seed=0, cfg=cfg)
    rows = []
    for i, spec in enumerate(specs):
        t0 = time.perf_counter()
        prob = gen._ScenePy(spec.replace(goal_q=None), mesh_resolution=0.05)
        goals = ik_goals(robot, spec, jax.random.PRNGKey(seed * 100003 + i), prob.mesh)
        t_ik = time.perf_counter() - t0
        if len(goals) == 0:
            status, wp = "no_ik_goal", None
        else:
            r = global_expert.plan_global(prob.start, goals, prob.is_valid, motion_valid=prob.motion_valid,
                                          shortcut_valid=prob.shortcut_valid, rng=np.random.default_rng(i),
                                          seed=seed * 100003 + i, cfg=cfg)
            status, wp = r.status, r.waypoints
        wall = time.perf_counter() - t0
        row = {"index": i, "scene": ev._scene_label(spec), "status": status, "time_s": wall, "ik_s": t_ik,
               "goals": int(len(goals))}
        if wp is not None:
            row.update(ev.score_trajectory(spec, wp))
        else:
            row.update({"success_paper": False, "success_mpinets": False})
        rows.append(row)
        print(json.dumps({k: row.get(k) for k in ("index", "scene", "status", "time_s", "success_paper",
                                                   "success_mpinets")}), flush=True)
    ok_p = [r["success_paper"] for r in rows]
    ok_m = [r["success_mpinets"] for r in rows]
    times = [r["time_s"] for r in rows]
    scenes = sorted({r["scene"] for r in rows})
    summary = {
        **provenance.provenance(), "machine": provenance.machine() + " (one process, one thread)",
        "set": str(set_path), "n": len(rows), "select": "spread", "planner": planner, "budget_s": budget,
        "success_paper_pct": 100.0 * float(np.mean(ok_p)), "success_mpinets_pct": 100.0 * float(np.mean(ok_m)),
        "time_s_mean": float(np.mean(times)), "time_s_median": float(np.median(times)),
        "per_scene": {s: {"n": sum(r["scene"] == s for r in rows),
                          "success_paper_pct": 100.0 * float(np.mean([r["success_paper"] for r in rows if r["scene"] == s]))}
                      for s in scenes},
        "rows": rows,
    }
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    dest = out / f"{pathlib.Path(set_path).stem}_{planner}_{budget:g}s.json{'.gz' if gz else ''}"
    tmp = dest.with_name(dest.name + ".tmp")
    text = json.dumps(ev._jsonable(summary), indent=1)
    tmp.write_bytes(gzip.compress(text.encode(), mtime=0) if gz else text.encode())
    os.replace(tmp, dest)
    return summary


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--set", required=True)
    ap.add_argument("--n", type=int, default=60)
    ap.add_argument("--planners", default="rrtconnect,bitstar")
    ap.add_argument("--budget", type=float, default=1.0, help="OMPL planning time per problem (s)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=str(RESULTS))
    ap.add_argument("--gzip", action="store_true", help="write <out>/<name>.json.gz (whole-set runs: about 1.6 MB a "
                    "set as JSON, which every device call would carry)")
    a = ap.parse_args(argv)
    for planner in a.planners.split(","):
        s = run(a.set, a.n, planner, a.budget, a.out, a.seed, gz=a.gzip)
        print(json.dumps({k: s[k] for k in ("planner", "budget_s", "n", "success_paper_pct", "success_mpinets_pct",
                                             "time_s_mean", "time_s_median")}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
