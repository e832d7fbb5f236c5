"""Does the fused cost kernel give XLA's J on the planner's own inputs? (#10)

Plans each problem twice in one process, once per kernel, with guidance weight w = 0: the chains are
then identical sample for sample (the gradient is multiplied by 0), so any difference in U_t or in the
final costs is the kernels' J differing on the same trajectories. Reports, per problem, whether the
K candidates are bit-identical, the largest relative difference of the final J, the steps where U_t
differs by more than 1e-3 relative, and the worst candidate (with its J under both kernels); writes the
worst candidate's waypoints too, so a disagreement can be reproduced on the CPU.

  python benchmarks/kernel_agreement.py --set data/testsets/v1/global.h5 --n 2 --kernels xla,pallas --out F.json
  (CPU dry run: --kernels xla,interpret --k 8)
"""
from __future__ import annotations

import argparse
import json
import pathlib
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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--set", required=True)
    ap.add_argument("--model", default=None)
    ap.add_argument("--n", type=int, default=2)
    ap.add_argument("--k", type=int, default=500)
    ap.add_argument("--bucket", type=int, default=8)
    ap.add_argument("--kernels", default="xla,pallas", help="reference first")
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    kernels = a.kernels.split(",")
    if len(kernels) != 2:
        print("error: --kernels needs exactly two, reference first", file=sys.stderr)
        return 2
    problems = ev.load_problems(a.set, a.n, select="spread")
    planners = {
        k: planner_lib.Planner(model_dir=a.model, cfg=planner_lib.PlannerConfig(
            guidance=guidance.GuidanceConfig(K=a.k, w=0.0), obstacle_bucket=a.bucket,
            costs=costs_lib.CostConfig(kernel=k)))
        for k in kernels
    }
    rows = []
    for i, spec in enumerate(problems):
        key = jax.random.PRNGKey(100 + i)
        r = {k: planners[k].plan(spec, key) for k in kernels}
        ref, new = r[kernels[0]], r[kernels[1]]
        same_cand = bool(np.array_equal(ref.candidates, new.candidates))
        ca, cb = np.asarray(ref.costs, np.float64), np.asarray(new.costs, np.float64)
        rel = np.abs(ca - cb) / np.maximum(np.abs(ca), 1e-6)
        worst = int(np.argmax(rel))
        ua, ub = np.asarray(ref.u_curve, np.float64), np.asarray(new.u_curve, np.float64)
        urel = np.abs(ua - ub) / np.maximum(np.abs(ua), 1e-12)
        bad_t = [int(t + 1) for t in np.flatnonzero(urel > 1e-3)][::-1]
        rows.append({
            "scene": ev._scene_label(spec), "candidates_identical": same_cand,
            "max_rel_cost_diff": float(rel.max()), "max_abs_cost_diff": float(np.abs(ca - cb).max()),
            "worst_candidate": worst, "worst_J": [float(ca[worst]), float(cb[worst])],
            "J_range": [float(ca.min()), float(ca.max())],
            "u_differs_at_t": bad_t[:40], "u_values_there": [[float(ua[t - 1]), float(ub[t - 1])] for t in bad_t[:10]],
            "start_steps": [int(ref.start_step), int(new.start_step)],
            "worst_waypoints": np.asarray(ref.candidates[worst], np.float64).round(7).tolist(),
        })
        print(json.dumps({k: v for k, v in rows[-1].items() if k != "worst_waypoints"}), flush=True)
    out = {**provenance(), "kernels": kernels, "k": a.k, "bucket": a.bucket, "set": a.set, "w": 0.0,
           "agree": all(r["candidates_identical"] and r["max_rel_cost_diff"] < 1e-4 and not r["u_differs_at_t"]
                        for r in rows),
           "rows": rows}
    p = pathlib.Path(a.out)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(json.dumps(out, indent=1))
    print(f"agree: {out['agree']} -> {p}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
