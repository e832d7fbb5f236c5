"""CHOMP on the planner's own costs as a Table 1 baseline (issue #9): success and time on one CPU core.

Usage: python experiments/chomp_baseline.py [--sets global,both,hybrid] [--n 40] [--seed 0]
           [--variant chomp] [--subset eval|tune] [--interleave] [--time-limit S] [--worker I/N] [--iterations N --restarts R --lambda-smooth L
           --eta E --max-step RAD --cost-step T --noise-std RAD --no-keep-best]
           [--out experiments/results/chomp_baseline]

Each problem gets what our planner gets: the start and the goal POSE. `chomp.ChompPlanner` takes
the goal through the planner's own IK and filters (`planner.Planner.goal`), runs CHOMP
(`chomp.chomp`: covariant gradient descent on lambda * smoothness + J, J the planner's sum of
costs) from the straight line plus R-1 noisy restarts, and returns the first restart that passes
the planner's final mesh check in (J at t = 0, objective) order. `evaluate.evaluate` then scores
it exactly as our planner is scored (same records, same summary.json / summary.md), one problem
per chunk. Results: <out>/<variant>/<set>/summary.json, the layout experiments/paper_tables.py
reads (`--eval <out>`).

--subset eval (default) takes `--n` problems spread over each set (`load_problems(select="spread")`,
the problems of our other Table 1 runs); --subset tune takes a disjoint tuning subset (10 spread
problems offset by 23 rows, moved off the eval rows) written under <out>/tune/<variant>/<set>, so
parameters can be chosen without looking at the evaluation problems.

--interleave plans each set in `evaluate`'s interleaved order, so a run stopped by --time-limit (seconds per set) has
scored an evenly spread sample of it and a later run with the same arguments continues it; --worker I/N makes this
process worker I of N sharing the folders (one per core: `evaluate(worker=...)`), whose plan times are then taken
beside N - 1 others.

Timing: one process, one thread (XLA's CPU intra-op pool and numba limited to one thread, as
experiments/ompl_baseline.py). Every obstacle-bucket shape is compiled on a warm-up problem
before the timed run, so plan_time_s is steady-state (goal IK + CHOMP + final mesh check).
"""
from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys
import time

os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1")
os.environ.setdefault("NUMBA_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax

from socdiff_jax import chomp, costs, provenance
from socdiff_jax import evaluate as ev

ROOT = pathlib.Path(__file__).resolve().parents[1]
RESULTS = ROOT / "experiments" / "results" / "chomp_baseline"
#: Rows of the tuning subset: 10 spread rows offset by this much (then moved off the eval rows).
TUNE_OFFSET, TUNE_N = 23, 10


def tune_indices(total: int, n_eval: int) -> list[int]:
    """Rows of the tuning subset of a set of `total` problems, disjoint from the n_eval spread rows."""
    avoid = set(ev.spread_indices(total, n_eval).tolist())
    out = []
    for i in (ev.spread_indices(total, TUNE_N) + TUNE_OFFSET).tolist():
        i = min(int(i), total - 1)
        while i in avoid or i in out:
            i = (i + 1) % total
        out.append(i)
    return out


def select_problems(set_path, n: int, subset: str) -> list:
    """The eval subset (n spread problems) or the disjoint tuning subset of one set."""
    if subset == "eval":
        return ev.load_problems(set_path, n, select="spread")
    specs = ev.load_problems(set_path)
    return [specs[i] for i in tune_indices(len(specs), n)]


def warm_up(planner: chomp.ChompPlanner, specs: list, seed: int) -> dict:
    """Plan one problem per obstacle bucket (untimed) so the timed run never compiles -> {bucket: s}."""
    seen, out = set(), {}
    for s in specs:
        b = costs.bucket_size(s.num_cuboids + s.num_cylinders, planner.cfg.obstacle_bucket)
        if b in seen:
            continue
        seen.add(b)
        t0 = time.perf_counter()
        planner.plan(s, jax.random.PRNGKey(10_000 + seed))
        out[b] = time.perf_counter() - t0
    return out


def run_set(name: str, args, cfg: chomp.ChompConfig, planner: chomp.ChompPlanner) -> dict:
    """Evaluate CHOMP on one set -> evaluate's summary dict (also written under out)."""
    set_path = ev.resolve_set(name, args.testsets_dir)
    set_name = set_path.stem
    specs = select_problems(set_path, args.n, args.subset)
    root = pathlib.Path(args.out) / ("tune" if args.subset == "tune" else "")
    out_dir = root / args.variant / set_name
    compile_s = warm_up(planner, specs, args.seed)
    meta = {"variant": args.variant, "set": set_name, "set_file": str(set_path), "n": len(specs),
            "select": "spread" if args.subset == "eval" else f"tune(offset {TUNE_OFFSET}, {TUNE_N} spread)",
            "seed": args.seed, "method": "chomp", "chomp": cfg.as_dict(),
            "goal": "pose (IK as the planner: planner.Planner.goal)",
            "selection": "first mesh-valid restart in (J at t=0, final objective) order",
            "machine": provenance.machine() + " (one process, one thread)"}
    if args.interleave:
        meta["order"] = "interleaved"
    t0 = time.perf_counter()
    summary = ev.evaluate(specs, planner, jax.random.PRNGKey(args.seed), out_dir, chunk=1,
                          progress=not args.quiet, meta=meta, resume=not args.no_resume,
                          interleave=args.interleave, time_limit=args.time_limit, worker=args.worker)
    summary["warm_up_s_per_bucket"] = {str(k): v for k, v in sorted(compile_s.items())}
    summary["wall_s"] = time.perf_counter() - t0
    ev.write_summary(out_dir, summary)
    return summary


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sets", default="global,both,hybrid", help="comma-separated set names or problem-set files")
    ap.add_argument("--testsets-dir", default=str(ROOT / ev.DEFAULT_TESTSETS_DIR))
    ap.add_argument("--n", type=int, default=40, help="problems per set, spread over it")
    ap.add_argument("--subset", choices=("eval", "tune"), default="eval")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--variant", default="chomp", help="folder name (the Table 1 run key)")
    ap.add_argument("--out", default=str(RESULTS))
    ap.add_argument("--no-resume", action="store_true", help="start over instead of reusing finished problems")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    ap.add_argument("--interleave", action="store_true", help="plan in interleaved order (a cut run is a spread sample)")
    ap.add_argument("--time-limit", type=float, default=None, help="seconds per set (evaluate's time_limit)")
    ap.add_argument("--worker", default=None, help="I/N: worker I of N processes sharing the folders")
    d = chomp.ChompConfig()
    ap.add_argument("--iterations", type=int, default=d.iterations)
    ap.add_argument("--restarts", type=int, default=d.restarts)
    ap.add_argument("--lambda-smooth", type=float, default=d.lambda_smooth)
    ap.add_argument("--eta", type=float, default=d.eta)
    ap.add_argument("--max-step", type=float, default=d.max_step_rad, help="trust region per iteration (rad)")
    ap.add_argument("--cost-step", type=int, default=d.cost_step, help="J evaluated at this diffusion step (0: raw)")
    ap.add_argument("--noise-std", type=float, default=d.noise_std_rad, help="restart noise std at its widest (rad)")
    ap.add_argument("--no-keep-best", action="store_true", help="return the last iterate, not the best by (J, F)")
    a = ap.parse_args(argv)
    try:
        cfg = chomp.ChompConfig(iterations=a.iterations, restarts=a.restarts, lambda_smooth=a.lambda_smooth,
                                eta=a.eta, max_step_rad=a.max_step, cost_step=a.cost_step, noise_std_rad=a.noise_std,
                                keep_best=not a.no_keep_best)
    except ValueError as exc:
        ap.error(str(exc))
    if a.worker is not None:
        try:
            a.worker = ev.parse_worker(a.worker)  # (I, N), as evaluate takes it
        except ValueError as exc:
            ap.error(f"--{exc}")
    if a.time_limit is not None and not a.time_limit > 0:
        ap.error(f"--time-limit must be > 0 seconds, got {a.time_limit}")
    planner = chomp.ChompPlanner(cfg)
    for name in a.sets.split(","):
        s = ev._jsonable(run_set(name, a, cfg, planner))
        o = s["overall"]
        print(json.dumps({"variant": a.variant, "set": s["meta"]["set"], "n": o["n"],
                          "success_paper_pct": o["success_paper_pct"], "success_mpinets_pct": o["success_mpinets_pct"],
                          "plan_time_s_mean": o["plan_time_s"]["mean"], "plan_time_s_median": o["plan_time_s"]["median"],
                          "wall_s": s["wall_s"], "commit": s["commit"], "date": s["date"]}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
