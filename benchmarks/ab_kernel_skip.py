"""Batch evaluation with the cost kernel's gradient pass skipping dead blocks (`CostConfig.kernel_skip_dead`) or not.

Usage: python benchmarks/ab_kernel_skip.py --set data/testsets/v2/global.h5 --out benchmarks/results/ab_skip_X.json
    [--model DIR] [--n 32] [--k 500] [--steps 0] [--P 16] [--repeats 2] [--bucket 16] [--kernel pallas]
    [--kernel-slice 16] [--ik-device cpu]

At P = 16 a guided step's value and gradient of the costs take about 14 ms on an H100 against a 2.7 ms value
(`benchmarks/results/costs_h100_s28_frames_20261224.json`): the fused kernel's gradient pass does about three
times the value's products for every pair of a robot box and an inflated obstacle, live or not. With skip_dead a
program (one block of rows, one guide, one slice of obstacle columns) branches past those products when none of its
pairs is live; they would add exactly 0, so the kernel alone gives the same bits (test, Pallas's interpreter), and
inside a compiled chain the same sums up to how the compiler contracts multiply-adds (on this CPU one candidate's
cost moved by 2e-7 relative in a K = 16 dry run). Two planners (each its own compiled program) plan the same n
spread problems, a cold pass each, then `repeats` alternations of a warm pass of each: wall time of each pass, how
many problems got the same choice (candidate, verdicts, start step) in every warm pass, and the largest relative
difference of a chosen candidate's cost. Only meaningful with --kernel pallas on a GPU (elsewhere both run the
same XLA path or the interpreter).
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

KEYS = ("candidate_index", "success_paper", "success_mpinets", "start_step")


def passes(planners: dict, problems, P: int, repeats: int, bucket: int) -> list[dict]:
    """A cold pass of each planner, then `repeats` alternations of a warm pass of each."""
    rows = []
    with tempfile.TemporaryDirectory() as d:
        for name, p in planners.items():
            rows.append({"variant": name, "cold": True,
                         "wall_s": ab_common.timed_pass(p, problems, pathlib.Path(d) / f"{name}_cold", P, bucket)[0]})
        for rep in range(repeats):
            for name, p in planners.items():
                wall, recs = ab_common.timed_pass(p, problems, pathlib.Path(d) / f"{name}{rep}", P, bucket)
                rows.append({"variant": name, "rep": rep, "wall_s": wall, "problems_per_s": len(problems) / wall,
                             "choices": [[r.get(k) for k in KEYS] for r in recs],
                             "costs": [r.get("cost") for r in recs]})
                print(json.dumps({k: v for k, v in rows[-1].items() if k in ("variant", "rep", "wall_s",
                                                                              "problems_per_s")}), flush=True)
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ab_common.add_batch_args(ap, repeats=2)
    a = ab_common.parse_batch_args(ap, argv)
    planners = {"full": ab_common.batch_planner(a), "skip_dead": ab_common.batch_planner(a, {"kernel_skip_dead": True})}
    problems = ev.load_problems(a.set, a.n, select="spread")
    rows = passes(planners, problems, a.P, a.repeats, a.bucket)
    warm = [r for r in rows if not r.get("cold")]
    agree = sum(len({json.dumps(r["choices"][i]) for r in warm}) == 1 for i in range(len(problems)))
    costs = np.array([[np.nan if c is None else c for c in r["costs"]] for r in warm], float)
    rel = np.abs(costs - costs[0]) / np.maximum(np.abs(costs[0]), 1e-12)
    med = {v: float(np.median([r["wall_s"] for r in warm if r["variant"] == v])) for v in planners}
    steps = a.steps or int(planners["full"].schedule.T)
    res = dict(provenance(), set=a.set, n=len(problems), k=a.k, chain_steps=steps, P=a.P, repeats=a.repeats,
               bucket=a.bucket, kernel=a.kernel, kernel_slice=a.kernel_slice, ik_device=a.ik_device,
               cores=os.cpu_count(), rows=rows, problems_same_choice_every_pass=agree,
               max_rel_chosen_cost_diff=float(np.nanmax(rel)) if np.isfinite(rel).any() else None, median_wall_s=med,
               speedup_skip_dead=med["full"] / med["skip_dead"])
    for p in planners.values():
        p.close()
    out = pathlib.Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=1, default=str))
    print(json.dumps({k: res[k] for k in ("problems_same_choice_every_pass", "max_rel_chosen_cost_diff", "median_wall_s",
                                          "speedup_skip_dead")}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
