"""Do the guided samples leave the joint limits on the problems we fail? Guidance variants side by
side (default: the chain against clip_x0, x0_hat clipped to the normalised box, which is the joint
limits but joint 6's low end; any `guidance.variant` name with --variants, e.g. xt,xt+xtclip).

Session 5's H200 evaluation failed 36 of 328 problems, 29 of them dresser; in 25 of the 36 the
returned (lowest-J) candidate is outside the joint limits. This replans some of those problems at
CPU scale (K candidates, same model, same keys) with and without clip_x0 and counts, over all K
candidates: within the joint limits, mesh-valid (the final check), and whether the plan succeeds.

  python experiments/limit_clip_probe.py --eval experiments/results/eval_h200_s5_20261213 --n 3 --k 32 \
      --out experiments/results/limit_clip_probe
  python experiments/limit_clip_probe.py --eval experiments/results/eval_h100_s7_pool_20261214/xt --set both \
      --scene tabletop --n 3 --k 32 --variants xt,xt+xtclip,dynamic --out experiments/results/xt_clip_probe
"""
from __future__ import annotations

import argparse
import functools
import json
import pathlib
import sys
import time

import jax
import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from socdiff_jax import evaluate as ev
from socdiff_jax import planner as planner_lib
from socdiff_jax.check import limit_excess, within_limits
from socdiff_jax.provenance import provenance


def picked_indices(eval_dir: pathlib.Path, set_name: str, n: int, n_ok: int, scene: str | None = None) -> list[int]:
    """The first n failed problems (paper's criterion) whose returned candidate left the limits, then
    the first n_ok solved ones, both in the run's planning order (chunk), so an interleaved run's
    scene mix is kept."""
    recs = sorted(ev.read_results(eval_dir / set_name), key=lambda r: (r["chunk"], r["index"]))
    recs = [r for r in recs if scene is None or r["scene_type"] == scene]
    bad = [r["index"] for r in recs if not r["success_paper"] and r.get("within_joint_limits") is False]
    good = [r["index"] for r in recs if r["success_paper"]]
    return bad[:n] + good[:n_ok]


@functools.cache
def planner(variant: str, k: int):
    """One Planner per variant for the whole run (a new one per plan would load the model and compile again)."""
    return planner_lib.Planner(cfg=planner_lib.variant_config(variant, K=k, obstacle_bucket=16))


def probe(problem, variant: str, k: int, key) -> dict:
    p = planner(variant, k)
    cfg = p.cfg
    t0 = time.perf_counter()
    r = p.plan(problem, key)
    wall = time.perf_counter() - t0
    cands = np.asarray(r.candidates, np.float64)
    in_lim = np.array([bool(np.all(within_limits(c))) for c in cands])
    p._checkers = {}
    checker = p._checker(problem.scene)  # the planner's own final check (MuJoCo meshes)
    # out-of-limit candidates fail the check's limit test anyway (and unclipped ones can swing tens of
    # radians, thousands of interpolated configurations): mesh-check only those within the limits
    valid = np.array([bool(ok) and checker.check_trajectory(c, resolution_rad=cfg.check_resolution_rad).valid
                      for c, ok in zip(cands, in_lim)])
    excess = limit_excess(cands)  # (K, H) radians outside the limits
    finite = np.all(np.isfinite(cands), axis=(1, 2))
    return {"variant": variant, "success": bool(r.success), "start_step": int(r.start_step),
            "within_limits_pct": 100.0 * in_lim.mean(), "mesh_valid_pct": 100.0 * valid.mean(),
            "finite_pct": 100.0 * finite.mean(),
            "median_max_excess_rad": float(np.median(excess[finite].max(axis=1))) if finite.any() else None,
            "min_cost": float(np.min(r.costs)), "plan_s": wall}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--eval", required=True, help="an evaluation folder with <set>/results_*.jsonl")
    ap.add_argument("--set", default="global")
    ap.add_argument("--n", type=int, default=3, help="failed problems (returned candidate outside the limits)")
    ap.add_argument("--n-ok", type=int, default=0, help="solved problems too (does clipping lose any?)")
    ap.add_argument("--k", type=int, default=32)
    ap.add_argument("--scene", default=None, help="only problems of this scene type")
    ap.add_argument("--variants", default="dynamic,dynamic+clip", help="guidance.variant names, comma list")
    ap.add_argument("--out", default=str(ROOT / "experiments" / "results" / "limit_clip_probe"))
    a = ap.parse_args()
    eval_dir = pathlib.Path(a.eval)
    meta = json.loads((eval_dir / a.set / "summary.json").read_text())["meta"]
    specs = ev.load_problems(meta["set_file"] if pathlib.Path(meta["set_file"]).is_file()
                             else ROOT / "data" / "testsets" / "v1" / f"{a.set}.h5")
    a.variants = a.variants.split(",")
    idx = picked_indices(eval_dir, a.set, a.n, a.n_ok, a.scene)
    recorded = {r["index"]: r["success_paper"] for r in ev.read_results(eval_dir / a.set)}
    from socdiff_jax.scene import io

    rows = []
    for i in idx:
        prob = io.to_problem(specs[i])
        for v in a.variants:
            r = probe(prob, v, a.k, jax.random.PRNGKey(i))
            r.update(index=i, scene_type=specs[i].scene_type, problem_type=specs[i].problem_type,
                     recorded_success_k500=recorded[i])
            rows.append(r)
            print(json.dumps(r), flush=True)
            write(pathlib.Path(a.out), a, eval_dir, idx, rows)  # a cut run keeps its finished rows
    write(pathlib.Path(a.out), a, eval_dir, idx, rows)
    print((pathlib.Path(a.out) / "probe.md").read_text())
    return 0


def _fmt(x, spec: str) -> str:
    """A table cell: '-' for a value older rows lack (or None)."""
    return "-" if x is None else format(x, spec)


def write(out: pathlib.Path, a, eval_dir: pathlib.Path, idx: list, rows: list) -> None:
    out.mkdir(parents=True, exist_ok=True)
    res = {**provenance(), "eval": str(eval_dir), "set": a.set, "k": a.k, "problems": idx, "rows": rows,
           "variants": a.variants, "complete": len(rows) == len(a.variants) * len(idx)}
    for v in a.variants:
        rs = [r for r in rows if r["variant"] == v]
        if not rs:
            continue
        res[f"summary_{v}"] = {"success": sum(r["success"] for r in rs), "problems": len(rs),
                                       "mean_within_limits_pct": float(np.mean([r["within_limits_pct"] for r in rs])),
                                       "mean_mesh_valid_pct": float(np.mean([r["mesh_valid_pct"] for r in rs]))}
    (out / "probe.json").write_text(json.dumps(res, indent=1))
    lines = [f"# Joint limits on failed problems: {' vs '.join(a.variants)}", "",
             (f"`experiments/limit_clip_probe.py`, K = {a.k} (CPU scale; the evaluation used 500), the shipped model, "
              f"problems {idx} of `{a.set}`: {eval_dir.name} failed the first {a.n} (returned candidate outside the "
              f"limits) and solved the other {a.n_ok} at K = 500 (column 'K=500'). Same key per problem for every row."),
             "",
             ("| problem | scene | type | K=500 success | variant | success | start | candidates within limits % | "
              "candidates mesh-valid % | candidates finite % | median of max radians outside the limits | min J |"),
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['index']} | {r['scene_type']} | {r['problem_type']} | {r['recorded_success_k500']} | "
                     f"{r['variant']} | {r['success']} | "
                     f"{r['start_step']} | {r['within_limits_pct']:.1f} | {r['mesh_valid_pct']:.1f} | "
                     f"{_fmt(r.get('finite_pct'), '.1f')} | {_fmt(r.get('median_max_excess_rad'), '.3g')} | "
                     f"{r['min_cost']:.3g} |")
    for v in a.variants:
        if f"summary_{v}" not in res:
            continue
        m = res[f"summary_{v}"]
        lines.append(f"| all | | | | {v} | {m['success']} of {m['problems']} | | {m['mean_within_limits_pct']:.1f} | "
                     f"{m['mean_mesh_valid_pct']:.1f} | | | |")
    (out / "probe.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    raise SystemExit(main())
