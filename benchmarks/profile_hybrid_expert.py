"""Profile the planned hybrid expert (`hybrid_planned.plan_hybrid_planned`) on generated problems (#6).

Problems are sampled as `socdiff data generate` samples them (`generate.make_problem`, the v2 test
sets' seeds: tabletop 0, cubby 1, dresser 3, per_scene 0) and the expert is called with the same
arguments as `generate.run_shard` (motion_valid, accept, obstacles, seed = `problem_seed`). Reports
per-problem wall time and status, the OMPL solves (validity checks used, whether the time limit and
not the check budget stopped them), a cProfile summary (cumulative and total time) of a second,
profiled pass, and the first call's time (numba compile / cache load) separately.

Usage: JAX_PLATFORMS=cpu python benchmarks/profile_hybrid_expert.py [--tabletop 6 --cubby 4 --dresser 3]
       [--save /tmp/before.npz] [--compare /tmp/before.npz] [--no-profile] [--top 30]
"""
from __future__ import annotations

import argparse
import cProfile
import io
import os
import pstats
import sys
import time

os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("NUMBA_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numba
import numpy as np

#: The v2 test sets' generation seeds (data/testsets/v2/cards/*.json).
SEEDS = {"tabletop": 0, "cubby": 1, "merged_cubby": 2, "dresser": 3}


def build_problems(family: str, n: int, seed: int, first: int = 0):
    """[(index, prob, ompl seed)] of the first n problems (index >= first) generate.py samples and keeps."""
    from socdiff_jax.data import generate

    cfg = generate.GenerationConfig(scenes=(family,), n=first + 10 * n + 10, seed=seed, hybrid_expert="planned")
    out, i = [], first
    while len(out) < n and i < cfg.n:
        try:
            _, _, _, prob = generate.make_problem(cfg, i)
        except Exception as exc:  # noqa: BLE001 - generate.py counts these as failures too
            print(f"  {family} {i}: problem generation failed ({exc!r:.80})", file=sys.stderr)
            i += 1
            continue
        if prob.goals is not None:
            out.append((i, prob, generate.problem_seed(cfg, i)))
        i += 1
    return out


def run_one(prob, seed: int):
    from socdiff_jax.data.hybrid_planned import plan_hybrid_planned

    return plan_hybrid_planned(prob.start, prob.goal_position, prob.goal_quat, prob.is_valid,
                               motion_valid=getattr(prob, "motion_valid", None), accept=prob.accept,
                               obstacles=getattr(prob, "obstacles", None), seed=seed)


class SolveLog:
    """Wraps `hybrid_planned._solve` to record each OMPL solve's checks and seconds."""

    def __init__(self):
        from socdiff_jax.data import hybrid_planned as hp

        self.hp, self.orig, self.rows = hp, hp._solve, []

        def solve(ob, og, ss, si, count, cfg):
            c0, t0 = count[0], time.perf_counter()
            ok = self.orig(ob, og, ss, si, count, cfg)
            self.rows.append((count[0] - c0, time.perf_counter() - t0, bool(ok)))
            return ok

        hp._solve = solve

    def take(self):
        rows, self.rows = self.rows, []
        return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tabletop", type=int, default=6)
    ap.add_argument("--cubby", type=int, default=4)
    ap.add_argument("--merged-cubby", type=int, default=0)
    ap.add_argument("--dresser", type=int, default=3)
    ap.add_argument("--first", type=int, default=0, help="first problem index of every family")
    ap.add_argument("--save", help="npz of every problem's waypoints / status / revised goal")
    ap.add_argument("--compare", help="an npz written by --save: report differences")
    ap.add_argument("--no-profile", action="store_true")
    ap.add_argument("--top", type=int, default=30)
    ap.add_argument("--json", help="write per-family seconds per problem, statuses and provenance here")
    ap.add_argument("--tag", default="", help="label saved in --json (e.g. which code ran)")
    a = ap.parse_args(argv)
    counts = {"tabletop": a.tabletop, "cubby": a.cubby, "merged_cubby": a.merged_cubby, "dresser": a.dresser}

    t0 = time.perf_counter()
    problems = {f: build_problems(f, n, SEEDS[f], a.first) for f, n in counts.items() if n > 0}
    print(f"built {sum(map(len, problems.values()))} problems in {time.perf_counter() - t0:.1f} s "
          f"(load {os.getloadavg()[0]:.2f})")

    log = SolveLog()
    from socdiff_jax.data import hybrid_planned as hp

    # Warm-up: numba compilation (or cache loading) and OMPL / module imports, kept out of the timings.
    # `warm_numba` (where the code has it) compiles the OMPL callbacks' kernels; a first problem of every
    # family then compiles the rest (the follower, the repulsion, the checkers).
    t0 = time.perf_counter()
    if hasattr(hp, "warm_numba"):
        hp.warm_numba()
    t1 = time.perf_counter()
    for probs in problems.values():
        run_one(probs[0][1], probs[0][2])
    t2 = time.perf_counter()
    print(f"warm-up: warm_numba {t1 - t0:.2f} s, one problem per family {t2 - t1:.2f} s "
          f"(numba compile / cache load + imports; the same problems take far less warm, below)")
    log.take()

    results, per_family = {}, {}
    print(f"{'family':<13}{'idx':>5}{'wall s':>8}  {'status':<10}{'att':>4}{'plan s':>8}{'track s':>8}  solves "
          "(checks, s, solved; * = stopped by time)")
    for f, probs in problems.items():
        walls = []
        for i, prob, seed in probs:
            t1 = time.perf_counter()
            res = run_one(prob, seed)
            w = time.perf_counter() - t1
            walls.append(w)
            solves = log.take()
            budget, limit = hp.HybridPlannedConfig.check_budget, hp.HybridPlannedConfig.time_limit
            desc = " ".join(f"({c},{s:.2f},{int(ok)}{'*' if c < budget and s >= 0.99 * limit else ''})"
                            for c, s, ok in solves)
            tm = res.times
            print(f"{f:<13}{i:>5}{w:>8.3f}  {res.status:<10}{tm.get('attempts', 0):>4}"
                  f"{tm.get('gripper_plan', 0):>8.3f}{tm.get('track', 0):>8.3f}  {desc}")
            results[f"{f}_{i}"] = res
        per_family[f] = walls
    print("per family: " + ", ".join(f"{f} {np.mean(w):.3f} s/problem (n={len(w)}, total {np.sum(w):.1f} s)"
                                     for f, w in per_family.items()) + f"; load {os.getloadavg()[0]:.2f}")

    if a.json:
        import json
        import pathlib

        from socdiff_jax.provenance import machine, provenance

        out = {**provenance(), "machine": machine() + " (one process; NUMBA/OMP one thread)", "tag": a.tag,
               "module": hp.__file__, "first": a.first, "load_avg_end": os.getloadavg()[0],
               "per_family": {f: {"n": len(w), "mean_s": float(np.mean(w)), "total_s": float(np.sum(w)),
                                  "wall_s": [float(x) for x in w]} for f, w in per_family.items()},
               "status": {k: r.status for k, r in results.items()}}
        pathlib.Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        pathlib.Path(a.json).write_text(json.dumps(out, indent=1))
        print(f"wrote {a.json}")
    arrays = {}
    for key, res in results.items():
        arrays[key + "/status"] = np.array(res.status)
        if res.waypoints is not None:
            arrays[key + "/waypoints"] = np.asarray(res.waypoints)
            arrays[key + "/goal_position"] = np.asarray(res.revised_goal_position)
            arrays[key + "/goal_quat"] = np.asarray(res.revised_goal_quat)
        arrays[key + "/final_miss"] = np.array(res.final_miss)
    sigs = {name: len(getattr(hp, name).signatures) for name in dir(hp)
            if isinstance(getattr(hp, name), numba.core.registry.CPUDispatcher)}
    many = {k: v for k, v in sigs.items() if v > 1}
    print(f"numba kernels compiled: {sum(v > 0 for v in sigs.values())}; with more than one signature: {many or 'none'}")
    if a.save:
        np.savez(a.save, **arrays)
        print(f"saved {a.save}")
    if a.compare:
        before = dict(np.load(a.compare))
        keys = sorted(set(before) | set(arrays))
        worst, bad = 0.0, []
        for k in keys:
            if k not in before or k not in arrays:
                bad.append(f"{k}: only in {'after' if k in arrays else 'before'}")
                continue
            x, y = before[k], arrays[k]
            if x.dtype.kind in "US":
                if str(x) != str(y):
                    bad.append(f"{k}: {x} -> {y}")
            elif x.shape != y.shape:
                bad.append(f"{k}: shape {x.shape} -> {y.shape}")
            elif not np.array_equal(x, y, equal_nan=True):
                d = float(np.nanmax(np.abs(x - y)))
                worst = max(worst, d)
                bad.append(f"{k}: max |diff| {d:.3g}")
        print(f"compare with {a.compare}: {len(keys)} arrays, {len(bad)} differ, worst {worst:.3g}")
        for b in bad[:40]:
            print("  " + b)

    if not a.no_profile:
        pr = cProfile.Profile()
        t0 = time.perf_counter()
        pr.enable()
        for probs in problems.values():
            for _, prob, seed in probs:
                run_one(prob, seed)
        pr.disable()
        log.take()
        print(f"\nprofiled pass: {time.perf_counter() - t0:.1f} s (cProfile overhead included)")
        for key in ("cumulative", "tottime"):
            s = io.StringIO()
            pstats.Stats(pr, stream=s).sort_stats(key).print_stats(a.top)
            text = s.getvalue()
            print(f"--- top {a.top} by {key}\n" + text[text.find("   ncalls"):])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
