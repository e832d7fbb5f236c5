"""Device smoke test: plan the example problems with a freshly trained model, K=500, T=256.

Usage: python3 benchmarks/device/plan_smoke.py MODEL_DIR OUT_JSON [problem.json ...]
Prints per-problem success, start step, J of the chosen candidate and stage timings; the
first plan includes the compile, the second plan of the same problem is the warm latency.
"""
import json
import sys
import time

import jax
import numpy as np

from socdiff_jax import provenance
from socdiff_jax.planner import Planner
from socdiff_jax.scene import io


def main() -> int:
    model_dir, out = sys.argv[1], sys.argv[2]
    paths = sys.argv[3:]
    planner = Planner(model_dir)
    rows = []
    for i, p in enumerate(paths):
        spec = io.load_problem(p)
        t0 = time.perf_counter()
        r = planner.plan(spec, jax.random.key(i))
        cold = time.perf_counter() - t0
        t0 = time.perf_counter()
        r2 = planner.plan(spec, jax.random.key(i))
        warm = time.perf_counter() - t0
        same = bool(np.array_equal(r.trajectory, r2.trajectory))
        row = dict(problem=p, success=bool(r.success), start_step=int(r.start_step), index=int(r.index),
                   num_checked=int(r.num_checked), cost=float(r.costs[r.index]), min_cost=float(np.min(r.costs)),
                   cold_s=cold, warm_s=warm, timings=r2.timings, deterministic=same, message=r.message,
                   u_curve=np.asarray(r.u_curve).tolist(), u_ema_curve=np.asarray(r.u_ema_curve).tolist())
        print(json.dumps({k: v for k, v in row.items() if not k.startswith('u_')}))
        rows.append(row)
    json.dump(dict(provenance.provenance(), rows=rows), open(out, "w"), indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
