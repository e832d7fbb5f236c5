"""Where a warm `evaluate` pass spends its host time: cProfile of the pipelined batch loop, top functions saved.

Usage: python benchmarks/profile_evaluate.py --set data/testsets/v2/global.h5 --out benchmarks/results/prof_X.json
    [--model DIR] [--n 32] [--k 64] [--steps 4] [--P 16] [--top 40] [--report-fk host|device]

Plans n problems spread over the set (in one obstacle bucket's order, so one compile) once cold, then profiles a
second, warm pass. A function's cumulative time includes its waits: a host call that blocks on a device result
waits for everything queued before it there (e.g. the next chunk's chain). --report-fk device plans with the
report's FK as it was before session 32 (a jitted JAX FK, `ab_report_fk.jax_right_gripper_pose`), to show that wait.
"""
from __future__ import annotations

import argparse
import cProfile
import json
import pathlib
import pstats
import sys
import tempfile

import jax

from socdiff_jax import evaluate as ev
from socdiff_jax import guidance
from socdiff_jax import planner as planner_lib
from socdiff_jax.check import report
from socdiff_jax.provenance import provenance

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import bench_plan  # benchmarks/, beside this script: its set of problems filling one bucket


def top_functions(stats: pstats.Stats, n: int, root: str) -> list[dict]:
    """The n functions of `stats` with the largest cumulative time, paths shown from `root` on."""
    rows = []
    for (path, line, name), (cc, nc, tt, ct, _) in stats.stats.items():
        short = path.split(root, 1)[-1].lstrip("/") if root in path else path.rsplit("site-packages/", 1)[-1]
        rows.append({"function": f"{short}:{line}({name})", "calls": nc, "tottime_s": tt, "cumtime_s": ct})
    return sorted(rows, key=lambda r: -r["cumtime_s"])[:n]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--set", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--model", default=None)
    ap.add_argument("--n", type=int, default=32)
    ap.add_argument("--k", type=int, default=64)
    ap.add_argument("--steps", type=int, default=4, help="chain steps (respaced; 0 = the model's T)")
    ap.add_argument("--P", type=int, default=16)
    ap.add_argument("--bucket", type=int, default=16)
    ap.add_argument("--top", type=int, default=40)
    ap.add_argument("--report-fk", choices=("host", "device"), default="host")
    a = ap.parse_args(argv)
    if a.report_fk == "device":
        import ab_report_fk

        report.right_gripper_pose = ab_report_fk.jax_right_gripper_pose()
    cfg = planner_lib.PlannerConfig(guidance=guidance.GuidanceConfig(K=a.k), obstacle_bucket=a.bucket)
    p = planner_lib.Planner(model_dir=a.model, cfg=cfg)
    if a.steps:
        p = p.respaced(a.steps)
    problems = bench_plan.filling_problems(a.set, a.bucket, a.n)
    with tempfile.TemporaryDirectory() as d:
        ev.evaluate(problems, p, jax.random.PRNGKey(0), pathlib.Path(d) / "cold", chunk=a.P, progress=False)
        compiles = p.trace_count
        prof = cProfile.Profile()
        prof.enable()
        s = ev.evaluate(problems, p, jax.random.PRNGKey(0), pathlib.Path(d) / "warm", chunk=a.P, progress=False)
        prof.disable()
    stats = pstats.Stats(prof)
    root = str(pathlib.Path(__file__).resolve().parents[1])
    res = dict(provenance(), set=a.set, n=len(problems), k=a.k, chain_steps=a.steps or int(p.schedule.T), P=a.P,
               bucket=a.bucket, report_fk=a.report_fk, recompiled=p.trace_count != compiles,
               pass_s=float(s["elapsed_s_this_call"]), total_profiled_s=float(stats.total_tt),
               success_paper_pct=s["overall"].get("success_paper_pct"),
               top=top_functions(stats, a.top, root))
    out = pathlib.Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=1, default=str))
    for r in res["top"][:25]:
        print(f"{r['cumtime_s']:8.2f} {r['tottime_s']:8.2f} {r['calls']:7d}  {r['function']}")
    print(json.dumps({k: res[k] for k in ("pass_s", "recompiled", "report_fk")}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
