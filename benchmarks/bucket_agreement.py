"""Does the obstacle bucket change a plan, and what does it cost? (#10, session 19)

The evaluations since session 11 pad every scene's obstacles to one bucket of 48 slots. That gives one compiled
program per variant, but the cost kernel then does the work of 64 columns (it pads to a power of two) on scenes
with 16 boxes or fewer, about two thirds of the v2 sets. This script plans the same problems with the default
planner once per bucket, in one process, with the same key. Per problem it reports:
- whether the K final candidates are bit-identical;
- the largest difference between them (rad);
- whether the chosen candidate and the verdict of the mesh check agree;
- each bucket's start step and warm stage times (chain, check, IK, total).
The first problem is planned once per bucket before the timed rows, so every timed plan is warm.

  python benchmarks/bucket_agreement.py --set data/testsets/v2/global.h5 --n 6 --buckets 16,48 --out F.json
  (CPU dry run: --k 4 --kernel interpret, or --kernel xla)

Problems are taken spread over the set among those whose scene holds at most --max-boxes boxes (default 16,
so that every bucket compiles one program).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import pathlib
import statistics
import sys

import jax
import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from socdiff_jax import costs as costs_lib
from socdiff_jax import evaluate as ev
from socdiff_jax import guidance
from socdiff_jax import planner as planner_lib
from socdiff_jax.provenance import provenance


def box_count(spec) -> int:
    """Obstacles of a problem's scene as the planner counts them (cuboids and cylinders)."""
    return len(spec.cuboid_centers) + len(spec.cylinder_centers)


def pick_problems(specs: list, n: int, max_boxes: int) -> list:
    """n problems spread over the set among those with at most max_boxes boxes, in set order."""
    small = [s for s in specs if box_count(s) <= max_boxes]
    if not small:
        raise SystemExit(f"error: no problem of this set has at most {max_boxes} boxes")
    idx = ev.spread_indices(len(small), min(n, len(small)))
    return [small[int(i)] for i in idx]


def compare(ref, new) -> dict:
    """How far two plans of one problem are apart: candidates, choice, verdict."""
    a, b = np.asarray(ref.candidates, np.float64), np.asarray(new.candidates, np.float64)
    return {
        "candidates_identical": bool(np.array_equal(a, b)),
        "max_abs_candidate_diff_rad": float(np.abs(a - b).max()),
        "same_choice": int(ref.index) == int(new.index),
        "same_verdict": bool(ref.success) == bool(new.success),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--set", required=True)
    ap.add_argument("--model", default=None)
    ap.add_argument("--n", type=int, default=6)
    ap.add_argument("--k", type=int, default=500)
    ap.add_argument("--buckets", default="16,48", help="obstacle buckets, reference first")
    ap.add_argument("--kernel", default="auto", help="CostConfig.kernel (auto: pallas on a GPU)")
    ap.add_argument("--kernel-slice", type=int, default=0, help="CostConfig.kernel_slice (16: slices of 16 columns)")
    ap.add_argument("--max-boxes", type=int, default=16)
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    buckets = [int(b) for b in a.buckets.split(",")]
    if len(buckets) < 2 or min(buckets) < a.max_boxes:
        print(f"error: --buckets needs two or more, each at least --max-boxes ({a.max_boxes})", file=sys.stderr)
        return 2
    problems = pick_problems(ev.load_problems(a.set), a.n, a.max_boxes)
    ccfg = dataclasses.replace(costs_lib.CostConfig.paper_default(), kernel=a.kernel, kernel_slice=a.kernel_slice)
    planners = {b: planner_lib.Planner(model_dir=a.model, cfg=planner_lib.PlannerConfig(
        guidance=guidance.GuidanceConfig(K=a.k), obstacle_bucket=b, costs=ccfg)) for b in buckets}
    for b in buckets:  # compile (or load) each bucket's program before anything is timed
        planners[b].plan(problems[0], jax.random.PRNGKey(99))
    rows = []
    for i, spec in enumerate(problems):
        key = jax.random.PRNGKey(100 + i)
        r = {b: planners[b].plan(spec, key) for b in buckets}
        ref = r[buckets[0]]
        row = {"scene": ev._scene_label(spec), "boxes": box_count(spec),
               "start_steps": [int(r[b].start_step) for b in buckets],
               "success": [bool(r[b].success) for b in buckets],
               "timings": {str(b): {k: float(v) for k, v in r[b].timings.items()} for b in buckets},
               "against_reference": {str(b): compare(ref, r[b]) for b in buckets[1:]}}
        rows.append(row)
        print(json.dumps(row), flush=True)
    chain = {str(b): statistics.median(row["timings"][str(b)]["chain"] for row in rows) for b in buckets}
    total = {str(b): statistics.median(row["timings"][str(b)]["total"] for row in rows) for b in buckets}
    out = {**provenance(), "buckets": buckets, "k": a.k, "kernel": a.kernel, "kernel_slice": a.kernel_slice, "set": a.set,
           "w": planners[buckets[0]].cfg.guidance.w, "n": len(rows),
           "identical": all(all(c["candidates_identical"] for c in row["against_reference"].values()) for row in rows),
           "verdicts_agree": sum(all(c["same_verdict"] for c in row["against_reference"].values()) for row in rows),
           "median_chain_s": chain, "median_total_s": total,
           "chain_ratio_to_reference": {b: chain[b] / chain[str(buckets[0])] for b in chain},
           "rows": rows}
    p = pathlib.Path(a.out)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(json.dumps(out, indent=1))
    print(json.dumps({k: out[k] for k in ("identical", "verdicts_agree", "n", "median_chain_s",
                                          "chain_ratio_to_reference")}))
    print(f"-> {p}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
