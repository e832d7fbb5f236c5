"""How much device memory one plan_batch chain asks for, by variant and P, without running it.

For each variant and P the planner's batch chain (`Planner._chain_batch_jit`, the program `plan_batch` runs) is
lowered and compiled for P problems of a test set (their scenes packed at the planner's obstacle bucket) and XLA's
memory analysis read: temporary bytes (what the allocator must find at once, beside arguments and outputs),
argument and output bytes. Nothing is planned, so a CPU gives a GPU's order of magnitude in minutes (each backend
fuses its own way: compare variants within one run and backend, not across). With --repeats N each compiled chain
also runs (warm, N times timed): the chain's time alone in one process, beside its memory.

  python benchmarks/chain_memory.py --set data/testsets/v2/global.h5 --k 500 --P 1,16 \
      --variants "dynamic+rad~w=0.008333,dynamic+rad%obb~w=0.008333" --out benchmarks/results/chain_memory_....json
"""
from __future__ import annotations

import argparse
import datetime
import json
import pathlib
import sys
import time

import jax
import jax.numpy as jnp

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks" / "device"))

from eval_sets import (
    split_fields,  # "dynamic+rad~w=0.008333" -> ("dynamic+rad", {"w": 0.008333})
)
from timing import (
    time_calls,  # benchmarks/timing.py, beside this script (as bench_costs imports it)
)

from socdiff_jax import evaluate as ev
from socdiff_jax import guidance
from socdiff_jax import planner as planner_lib
from socdiff_jax.provenance import commit, machine


def chain_memory(planner, problems: list, P: int, repeats: int = 0) -> dict:
    """Compile the batch chain for the first P problems and read its memory analysis (bytes); with repeats > 0, also
    run the compiled chain once to warm it and then `repeats` times (its median wall time: the chain alone, one
    process, no IK or check; session 28 asked whether the oriented costs' chain is slower than their bench says)."""
    batch = [planner._as_problem(p) for p in problems[:P]]  # scene.io.ProblemSpec -> the planner's Problem
    keys = jax.random.split(jax.random.PRNGKey(0), P)  # one chain key a problem: only the shapes matter here
    obstacles = planner.obstacles([p.scene for p in batch])
    starts = jnp.stack([jnp.asarray(p.start, jnp.float32) for p in batch])
    goals = jnp.stack([jnp.asarray(p.goal_q, jnp.float32) for p in batch])  # the stored goal (no IK: shapes only)
    lockstep = planner.cfg.lockstep_batch()
    fn = planner._chain_batch_jit[lockstep]
    t0 = time.perf_counter()
    args = (planner.model.params, starts, goals, obstacles, keys, guidance.with_traced_start(planner.cfg.guidance))
    compiled = fn.lower(*args).compile()
    compile_s = time.perf_counter() - t0
    m = compiled.memory_analysis()
    row = {"P": P, "lockstep": lockstep, "bucket": int(obstacles.mask.shape[-1]), "compile_s": compile_s,
           "temp_bytes": int(m.temp_size_in_bytes), "argument_bytes": int(m.argument_size_in_bytes),
           "output_bytes": int(m.output_size_in_bytes)}
    if repeats > 0:  # the first run (allocation, autotuned kernels) is not timed
        t = time_calls(lambda: jax.block_until_ready(compiled(*args)), repeats, warmup=1)
        row.update(repeats=repeats, run_s_median=t.median_s, run_s_min=t.min_s, run_s_per_problem=t.median_s / P)
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--set", type=pathlib.Path, required=True, help="a test set (.h5); its first problems are used")
    ap.add_argument("--model", default=None, help="model folder (default: the shipped one)")
    ap.add_argument("--k", type=int, default=500)
    ap.add_argument("--P", default="1,16", help="problems per chain, comma list")
    ap.add_argument("--variants", default="dynamic+rad~w=0.008333", help="comma list of evaluate variants")
    ap.add_argument("--bucket", type=int, default=16, help="PlannerConfig.obstacle_bucket")
    ap.add_argument("--kernel", default="xla", help="CostConfig.kernel (xla on a CPU; pallas on a GPU)")
    ap.add_argument("--repeats", type=int, default=0,
                    help="also run each compiled chain (once warm, then this many times timed); 0: compile only")
    ap.add_argument("--tag", default="", help="a label kept in the output (e.g. which form of the code ran)")
    ap.add_argument("--out", type=pathlib.Path, required=True)
    a = ap.parse_args(argv)
    Ps = [int(x) for x in a.P.split(",") if x]
    if not Ps or min(Ps) < 1 or a.k < 1 or a.repeats < 0:
        ap.error("--P needs positive integers, --k must be >= 1 and --repeats >= 0")
    problems = ev.load_problems(a.set, max(Ps), use_goal_q=True)
    if len(problems) < max(Ps):
        ap.error(f"{a.set}: {len(problems)} problems, fewer than P = {max(Ps)}")
    rows = []
    for variant in [v for v in a.variants.split(",") if v]:
        named, fields = split_fields(variant)
        cfg = planner_lib.variant_config(named, K=a.k, obstacle_bucket=a.bucket, kernel=a.kernel, **fields)
        planner = planner_lib.Planner(model_dir=a.model, cfg=cfg)
        for P in Ps:
            row = {"variant": variant, **chain_memory(planner, problems, P, a.repeats)}
            rows.append(row)
            ran = f", runs in {row['run_s_median']:.3f} s" if a.repeats else ""
            print(f"chain_memory {variant} P={P}: temp {row['temp_bytes'] / 2**30:.2f} GiB "
                  f"(compiled in {row['compile_s']:.0f} s{ran})", flush=True)
    out = {"machine": machine(), "backend": jax.default_backend(), "jax": jax.__version__, "commit": commit(),
           "socdiff_jax": str(pathlib.Path(planner_lib.__file__).parent), "tag": a.tag,
           "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"), "set": str(a.set),
           "k": a.k, "kernel": a.kernel, "rows": rows}
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(out, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
