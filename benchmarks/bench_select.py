"""The planner's final check (`Planner._select`) on a chain's real candidates: the report-building check against the
verdict-only one (`MeshChecker.trajectory_valid`, session 30), on the same candidates, with their answers compared.

Usage: python benchmarks/bench_select.py --set data/testsets/v2/global.h5 --out benchmarks/results/select_X.json
    [--n 8] [--k 500] [--steps 16] [--repeats 3] [--workers 2,8]

Plans n problems spread over the set (K samples, a respaced chain of --steps steps so that a CPU can run it), then
times the selection over each problem's candidates both ways: the old loop (check_trajectory(...).valid over every
configuration of each candidate, in ascending J order, until one passes) and the new one (the limits first, a
coarse pass, return at the first collision). The two must pick the same candidate with the same verdict and count;
the speed-up is largest where no candidate passes and all K are checked.

--workers W1,W2: the n problems' selections as one batch (what `Planner.finish_batch` runs for a chunk of n),
in this process one after another, against `check.select.SelectPool(W)` (PlannerConfig.check_workers = W; the
pool started and warmed by one batch first, its start-up timed apart); the answers must be the same.
"""
from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys
import time

import jax
import numpy as np

from socdiff_jax import evaluate as ev
from socdiff_jax import guidance
from socdiff_jax import planner as planner_lib
from socdiff_jax.provenance import provenance

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import ab_common  # benchmarks/, beside this script


class _ReportChecker:
    """The old path: a MeshChecker seen through check_trajectory only (the planner then builds every report)."""

    def __init__(self, checker):
        self._c = checker

    def check_trajectory(self, w, resolution_rad):
        return self._c.check_trajectory(w, resolution_rad=resolution_rad)


def batch(p, jobs, workers, repeats: int) -> dict:
    """The jobs' selections as one batch: here, one after another (each with a fresh checker, as a chunk builds
    its scenes' models), then through SelectPool(w) for each w; medians of `repeats` and the answers compared."""
    from socdiff_jax.check import MeshChecker
    from socdiff_jax.check import select as check_select

    kw = {"max_checks": p.cfg.max_checks, "resolution_rad": p.cfg.check_resolution_rad}
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        here = [check_select.select_candidate(lambda s=s: MeshChecker(s), t, c, **kw) for s, t, c in jobs]
        times.append(time.perf_counter() - t0)
    out = {"problems": len(jobs), "cores": os.cpu_count(), "here_s": float(np.median(times)), "pools": [],
           "answers": [list(x) for x in here]}
    for w in workers:
        with check_select.SelectPool(w) as pool:
            t0 = time.perf_counter()
            first = pool.select(jobs, **kw)  # starts the workers (Python, numpy, MuJoCo, jax imported)
            start_s = time.perf_counter() - t0
            times, same = [], first == here
            for _ in range(repeats):
                t0 = time.perf_counter()
                same &= pool.select(jobs, **kw) == here
                times.append(time.perf_counter() - t0)
        out["pools"].append({"workers": w, "first_batch_s": start_s, "median_s": float(np.median(times)),
                             "speedup": out["here_s"] / max(float(np.median(times)), 1e-12), "same_answers": same})
    out["all_same"] = all(q["same_answers"] for q in out["pools"])
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ab_common.add_problem_args(ap, n=8, steps=16)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--workers", default="", help="SelectPool sizes to time against this process (e.g. 2,8)")
    a = ap.parse_args(argv)
    workers = [int(w) for w in a.workers.split(",") if w]
    if any(w < 1 for w in workers):
        ap.error(f"--workers: each value must be >= 1, got {a.workers}")
    cfg = planner_lib.PlannerConfig(guidance=guidance.GuidanceConfig(K=a.k), obstacle_bucket=16)
    p = planner_lib.Planner(model_dir=a.model, cfg=cfg)
    T = int(p.schedule.T)
    if a.steps:
        p = p.respaced(a.steps)
    from socdiff_jax.check import MeshChecker

    rows, jobs = [], []
    for i, spec in enumerate(ev.load_problems(a.set, a.n, select="spread")):
        r = p.plan(spec, jax.random.PRNGKey(i))
        scene = p._as_problem(spec).scene
        trajs, cost = np.asarray(r.candidates, np.float64), np.asarray(r.costs)
        jobs.append((scene, trajs, cost))
        row = {"scene": ev._scene_label(spec), "success": bool(r.success), "num_checked": int(r.num_checked)}
        for name, wrap in (("report", _ReportChecker), ("verdict", None)):
            times, answers = [], set()
            for _ in range(a.repeats):
                checker = MeshChecker(scene)
                p._checkers = {id(scene): (scene, checker if wrap is None else wrap(checker))}
                t0 = time.perf_counter()
                answers.add(p._select(scene, trajs, cost))
                times.append(time.perf_counter() - t0)
            row[name] = {"median_s": float(np.median(times)), "answer": list(answers.pop()), "same_each_repeat":
                         not answers}
        row["same_answer"] = row["report"]["answer"] == row["verdict"]["answer"]
        row["speedup"] = row["report"]["median_s"] / max(row["verdict"]["median_s"], 1e-12)
        rows.append(row)
        print(json.dumps({k: row[k] for k in ("scene", "success", "num_checked", "same_answer", "speedup")}
                         | {"report_s": row["report"]["median_s"], "verdict_s": row["verdict"]["median_s"]}), flush=True)
    res = dict(provenance(), set=a.set, k=a.k, chain_steps=a.steps or T, repeats=a.repeats, rows=rows,
               cores=os.cpu_count(), all_same=all(r["same_answer"] for r in rows),
               total_report_s=sum(r["report"]["median_s"] for r in rows),
               total_verdict_s=sum(r["verdict"]["median_s"] for r in rows))
    if workers:
        res["batch"] = batch(p, jobs, workers, a.repeats)
        print(json.dumps({k: v for k, v in res["batch"].items() if k != "answers"}), flush=True)
        res["all_same"] = res["all_same"] and res["batch"]["all_same"]
    out = pathlib.Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=1, default=str))
    print(json.dumps({"all_same": res["all_same"], "total_report_s": res["total_report_s"],
                      "total_verdict_s": res["total_verdict_s"]}))
    return 0 if res["all_same"] else 1


if __name__ == "__main__":
    sys.exit(main())
