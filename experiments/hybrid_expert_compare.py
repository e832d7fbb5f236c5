"""Compare the two hybrid experts on the same problems: `hybrid_expert.plan_hybrid` (straight
gripper path + DLS IK) and `hybrid_planned.plan_hybrid_planned` (OMPL AORRTC gripper plan
+ DLS IK with null-space obstacle repulsion), defaults of HybridPlannedConfig.

Problems come from `socdiff_jax.data.generate.make_problem` with one family per run
(GenerationConfig(scenes=(family,), seed=SEED)), i.e. exactly what `socdiff data generate
--scenes FAMILY --seed SEED` attempts as problems 0..N-1, with its checkers (sphere model with
a mesh fallback for validity, the MuJoCo mesh check as `accept`). Every stored trajectory is
re-checked here by an independent MuJoCo mesh check at 0.01 rad.

    JAX_PLATFORMS=cpu python experiments/hybrid_expert_compare.py --per-family 24 --seed 7

Writes experiments/results/data/hybrid_expert_compare.json and .md.
"""
from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys
import time

os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import numpy as np

FAMILIES = ("tabletop", "cubby", "merged_cubby", "dresser")
OUT = pathlib.Path(__file__).parent / "results" / "data"


def run_family(family: str, n: int, seed: int, progress: bool = True) -> dict:
    """Both experts on problems 0..n-1 of one family; per-problem rows and per-expert summaries."""
    from tqdm import tqdm

    from socdiff_jax import check
    from socdiff_jax.data import generate as gen
    from socdiff_jax.data.hybrid_expert import plan_hybrid
    from socdiff_jax.data.hybrid_planned import plan_hybrid_planned

    cfg = gen.GenerationConfig(scenes=(family,), n=n, seed=seed)
    rows = []
    for i in tqdm(range(n), desc=family, disable=not progress):
        row: dict = {"index": i}
        t = time.perf_counter()
        try:
            _, ptype, _, prob = gen.make_problem(cfg, i)
        except Exception as exc:  # noqa: BLE001 - a sampler giving up is counted, as generate.py does
            row.update(problem_type=None, error=repr(exc)[:200], problem_s=time.perf_counter() - t)
            rows.append(row)
            continue
        row.update(problem_type=ptype, problem_s=round(time.perf_counter() - t, 4))
        independent = check.MeshChecker(gen._NumpyScene(prob.obstacles))
        # The problem's values are passed as defaults: the functions run within this iteration.
        runs = {
            "simple": lambda prob=prob: plan_hybrid(prob.start, prob.goal_position, prob.goal_quat, prob.is_valid,
                                                    motion_valid=prob.motion_valid, accept=prob.accept),
            "planned": lambda prob=prob, i=i: plan_hybrid_planned(
                prob.start, prob.goal_position, prob.goal_quat, prob.is_valid, motion_valid=prob.motion_valid,
                accept=prob.accept, obstacles=prob.obstacles, seed=gen.problem_seed(cfg, i)),
        }
        for name, fn in runs.items():
            t = time.perf_counter()
            res = fn()
            out = {"status": res.status, "seconds": round(time.perf_counter() - t, 4),
                   "final_miss_m": None if not np.isfinite(res.final_miss) else round(res.final_miss, 5)}
            if name == "planned":
                out["gripper_planned"] = bool(res.times.get("gripper_planned", 0.0))
                out["attempts"] = int(res.times.get("attempts", 0))
                out["solved_by_simple_fallback"] = bool(res.waypoints is not None and res.times.get("simple_fallback"))
            if res.waypoints is not None:
                rep = independent.check_trajectory(res.waypoints, resolution_rad=0.01)
                out["independent_mesh_valid"] = bool(rep.valid)
            row[name] = out
        rows.append(row)
    return {"rows": rows, "summary": {name: summarise(rows, name) for name in ("simple", "planned")}}


def summarise(rows: list, name: str) -> dict:
    """Solved count, failure reasons and seconds per problem of one expert over a family's rows."""
    runs = [r[name] for r in rows if name in r]
    solved = [r for r in runs if r["status"] == "ok"]
    fails: dict = {}
    for r in runs:
        if r["status"] != "ok":
            fails[r["status"]] = fails.get(r["status"], 0) + 1
    secs = [r["seconds"] for r in runs]
    return {
        "attempted": len(runs),
        "problem_generation_failed": sum("error" in r for r in rows),
        "solved": len(solved),
        "failures": dict(sorted(fails.items())),
        "independent_mesh_invalid": sum(not r.get("independent_mesh_valid", True) for r in solved),
        "seconds_per_problem_mean": round(float(np.mean(secs)), 4) if secs else None,
        "seconds_per_problem_median": round(float(np.median(secs)), 4) if secs else None,
        "gripper_planned": sum(r.get("gripper_planned", False) for r in runs) if name == "planned" else None,
        "solved_by_simple_fallback": (sum(r.get("solved_by_simple_fallback", False) for r in runs)
                                      if name == "planned" else None),
    }


def markdown(result: dict) -> str:
    """The comparison table in Markdown."""
    p = result["provenance"]
    lines = [
        "# Hybrid experts compared on the same problems",
        "",
        f"- machine: {p['machine']}; date: {p['date']}; commit: {p['commit']}",
        (f"- problems: `generate.make_problem(GenerationConfig(scenes=(FAMILY,), seed={result['seed']}), i)`, "
         f"i < {result['per_family']} per family; both experts get generate.py's checkers "
         "(sphere model + mesh fallback, MuJoCo mesh `accept`)"),
        ("- simple = `hybrid_expert.plan_hybrid` (straight gripper path + DLS IK); planned = "
         "`hybrid_planned.plan_hybrid_planned` (floating-gripper plan with OMPL AORRTC, 1 s / 50k checks "
         "per plan, up to 3 plans for each of the target and the target turned by pi about the gripper z, "
         "+ DLS IK with null-space obstacle repulsion and joint-limit avoidance)"),
        "- every stored trajectory re-checked by MuJoCo meshes at 0.01 rad (column 'indep. invalid')",
        f"- wall time of the run: {result['wall_s']:.0f} s (1 core, nice 10, shared machine)",
        "",
        ("| family | expert | solved | failures | indep. invalid | s / problem (mean, median) | gripper planned "
         "(last attempt) | solved by the simple fallback |"),
        "|---|---|---|---|---|---|---|---|",
    ]
    for fam, d in result["families"].items():
        for name in ("simple", "planned"):
            s = d["summary"][name]
            gp = "" if s["gripper_planned"] is None else str(s["gripper_planned"])
            fb = "" if s.get("solved_by_simple_fallback") is None else str(s["solved_by_simple_fallback"])
            lines.append(f"| {fam} | {name} | {s['solved']}/{s['attempted']} | {s['failures']} | "
                         f"{s['independent_mesh_invalid']} | {s['seconds_per_problem_mean']}, "
                         f"{s['seconds_per_problem_median']} | {gp} | {fb} |")
    tot = {n: sum(d["summary"][n]["solved"] for d in result["families"].values()) for n in ("simple", "planned")}
    att = sum(d["summary"]["simple"]["attempted"] for d in result["families"].values())
    lines += ["", f"Total solved: simple {tot['simple']}/{att}, planned {tot['planned']}/{att}."]
    both = sum(1 for d in result["families"].values() for r in d["rows"]
               if r.get("simple", {}).get("status") == "ok" and r.get("planned", {}).get("status") != "ok")
    lines.append(f"Problems solved by simple but not by planned: {both}.")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--per-family", type=int, default=24)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--families", default=",".join(FAMILIES))
    ap.add_argument("--out", default=str(OUT / "hybrid_expert_compare"), help="output path without extension")
    args = ap.parse_args(argv)
    from socdiff_jax import provenance

    t0 = time.perf_counter()
    fams = [f for f in args.families.split(",") if f]
    import dataclasses

    from socdiff_jax.data.hybrid_planned import HybridPlannedConfig

    result = {"provenance": provenance.provenance(), "seed": args.seed, "per_family": args.per_family,
              "planned_config": dataclasses.asdict(HybridPlannedConfig()), "families": {}}
    result["machine"], result["date"], result["commit"] = (result["provenance"][k] for k in ("machine", "date", "commit"))
    for fam in fams:
        result["families"][fam] = run_family(fam, args.per_family, args.seed)
    result["wall_s"] = time.perf_counter() - t0
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps(result, indent=1))
    out.with_suffix(".md").write_text(markdown(result))
    print(markdown(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
