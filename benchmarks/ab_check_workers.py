"""Batch evaluation with the final checks here against the checks in worker processes, on one compiled planner.

Usage: python benchmarks/ab_check_workers.py --set data/testsets/v2/global.h5 --out benchmarks/results/ab_X.json
    [--model DIR] [--n 16] [--k 500] [--steps 32] [--P 8] [--workers 2] [--repeats 3] [--bucket 16]
    [--kernel xla|pallas] [--kernel-slice 16] [--ik-device default|cpu]

One Planner with PlannerConfig.check_workers = W and its `with_host(check_workers=0)` share their compiled
chain, so the two differ in where the checks run and in nothing else. After one cold pass (the compiles and the
pool's start), `evaluate`'s pipelined batch loop runs over the same n problems (spread over the set) with each,
alternated `repeats` times: wall time of each pass, the sum of the records' check times, and each problem's
chosen candidate (which must be the same in every pass: the same chains, the same checks).
"""
from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys
import tempfile

import numpy as np

from socdiff_jax import evaluate as ev
from socdiff_jax.provenance import provenance

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import ab_common  # benchmarks/, beside this script


def passes(p_pool, p_here, problems, P: int, repeats: int, bucket: int) -> list[dict]:
    """Alternated warm passes of the two planners over the problems (after one cold pass of p_pool)."""
    rows = []
    with tempfile.TemporaryDirectory() as d:
        rows.append({"variant": "cold", "wall_s": ab_common.timed_pass(p_pool, problems, pathlib.Path(d) / "cold", P,
                                                                       bucket)[0]})
        for rep in range(repeats):
            for name, p in (("workers", p_pool), ("here", p_here)):
                wall, recs = ab_common.timed_pass(p, problems, pathlib.Path(d) / f"{name}{rep}", P, bucket)
                rows.append({"variant": name, "rep": rep, "wall_s": wall, "problems_per_s": len(problems) / wall,
                             "check_s_sum": float(sum(r["timings"]["check"] for r in recs)),
                             "chosen": [r["candidate_index"] for r in recs],
                             "success": [bool(r["success_paper"]) for r in recs]})
                print(json.dumps({k: v for k, v in rows[-1].items() if k not in ("chosen", "success")}), flush=True)
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ab_common.add_batch_args(ap, repeats=3)
    ap.add_argument("--workers", type=int, default=2, help="PlannerConfig.check_workers of the pool variant")
    a = ap.parse_args(argv)
    if a.workers < 1 or a.P < 2 or a.repeats < 1:
        ap.error("--workers must be >= 1, --P >= 2 (a lone plan checks here) and --repeats >= 1")
    p_pool = ab_common.batch_planner(a, check_workers=a.workers)
    p_here = p_pool.with_host(check_workers=0)  # the same compiled chains, its own (empty) checker cache, no pool
    problems = ev.load_problems(a.set, a.n, select="spread")
    try:
        rows = passes(p_pool, p_here, problems, a.P, a.repeats, a.bucket)
    finally:
        p_pool.close()
    warm = [r for r in rows if r["variant"] != "cold"]
    same = len({json.dumps(r["chosen"]) for r in warm}) == 1
    med = {v: float(np.median([r["wall_s"] for r in warm if r["variant"] == v])) for v in ("workers", "here")}
    res = dict(provenance(), set=a.set, n=len(problems), k=a.k, chain_steps=a.steps or int(p_pool.schedule.T), P=a.P,
               workers=a.workers, repeats=a.repeats, bucket=a.bucket, kernel=a.kernel, kernel_slice=a.kernel_slice,
               ik_device=a.ik_device, cores=os.cpu_count(), affinity=sorted(os.sched_getaffinity(0)), rows=rows,
               same_chosen_every_pass=same, median_wall_s=med, speedup_workers=med["here"] / med["workers"])
    out = pathlib.Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=1, default=str))
    print(json.dumps({"same_chosen_every_pass": same, "median_wall_s": med, "speedup_workers": res["speedup_workers"]}))
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
