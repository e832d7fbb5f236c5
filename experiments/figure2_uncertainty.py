"""Figure 2 of the paper with our data: the uniformity U_t of the softmax cost weights, its EMA U~_t,
and the step where the detector starts guidance, for a few problems planned by the shipped model.

Plans each problem with the full planner (dynamic start) and plots the recorded U curves over the
reverse chain (t = T down to 1); the curves after the start step are under guidance. Saves the curves
with card, date and commit. Usage:
  python experiments/figure2_uncertainty.py --set data/testsets/v1/global.h5 --n 2 --k 64 \
      --out experiments/results/figure2
K changes U_t (a softmax over K samples): say which K a figure used (the paper's is 500).

  python experiments/figure2_uncertainty.py --from-bench benchmarks/results/plan_h200_s6_base_20261213.json \
      --out experiments/results/figure2_h200_k500
draws the figure from the U curves a device run of `benchmarks/bench_plan.py` (latency section) recorded,
with that run's card, date and commit, instead of planning here.
"""
from __future__ import annotations

import argparse
import json
import pathlib
import time

import jax
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from socdiff_jax import evaluate as ev  # noqa: E402
from socdiff_jax import guidance  # noqa: E402
from socdiff_jax import planner as planner_lib  # noqa: E402
from socdiff_jax.provenance import provenance  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--set", default="data/testsets/v1/global.h5")
    ap.add_argument("--n", type=int, default=2, help="problems spread over the set")
    ap.add_argument("--k", type=int, default=500)
    ap.add_argument("--model", default=None)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="experiments/results/figure2")
    ap.add_argument("--from-bench", default=None,
                    help="a bench_plan.py result file: draw its latency rows' recorded curves instead of planning")
    a = ap.parse_args(argv)
    out = pathlib.Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    gcfg = guidance.GuidanceConfig(K=a.k)
    if a.from_bench:
        return _from_bench(pathlib.Path(a.from_bench), out, gcfg)
    p = planner_lib.Planner(model_dir=a.model, cfg=planner_lib.PlannerConfig(guidance=gcfg, obstacle_bucket=8))
    rows = []
    for i, spec in enumerate(ev.load_problems(a.set, a.n, select="spread")):
        t0 = time.perf_counter()
        r = p.plan(spec, jax.random.PRNGKey(a.seed + i))
        rows.append({"scene": ev._scene_label(spec), "start_step": int(r.start_step), "success": bool(r.success),
                     "u_curve": np.asarray(r.u_curve).tolist(), "u_ema_curve": np.asarray(r.u_ema_curve).tolist(),
                     "plan_s": time.perf_counter() - t0})
        print(json.dumps({k: v for k, v in rows[-1].items() if not k.startswith("u_")}), flush=True)
    res = dict(provenance(), set=a.set, k=a.k, gamma=gcfg.gamma, epsilon_rel=gcfg.epsilon_rel, lam=gcfg.lam, rows=rows)
    _write(res, out, gcfg)
    return 0


def _from_bench(path: pathlib.Path, out: pathlib.Path, gcfg) -> int:
    """Rows of a bench_plan.py latency section (dynamic start) -> the same figure, the bench run's provenance."""
    b = json.loads(path.read_text())
    sections = [s for s in b.get("latency", []) if s.get("start", "dynamic") == "dynamic"]
    if not sections or not sections[0].get("rows"):
        raise SystemExit(f"{path}: no latency rows with U curves")
    sec = sections[0]
    rows = [{"scene": r["scene"], "start_step": r["start_step"], "success": r["success"], "u_curve": r["u_curve"],
             "u_ema_curve": r["u_ema_curve"]} for r in sec["rows"]]
    res = {k: b.get(k) for k in ("card", "machine", "date", "commit", "jax", "python", "device")}
    res.update(source=str(path), set=b.get("set"), k=sec.get("k", b.get("k")), gamma=gcfg.gamma,
               epsilon_rel=gcfg.epsilon_rel, lam=gcfg.lam, cost_kernel=b.get("kernel"), rows=rows)
    _write(res, out, gcfg)
    return 0


def _write(res: dict, out: pathlib.Path, gcfg) -> None:
    """figure2.json (the curves and provenance) and figure2.png."""
    rows = res["rows"]
    (out / "figure2.json").write_text(json.dumps(res, indent=1, default=str))
    fig, axes = plt.subplots(1, len(rows), figsize=(5 * len(rows), 3.6), squeeze=False)
    for ax, row in zip(axes[0], rows):
        u, ue = np.asarray(row["u_curve"]), np.asarray(row["u_ema_curve"])
        t = np.arange(1, len(u) + 1)  # index t - 1 holds step t
        ax.plot(t, u, lw=0.8, label="U_t (raw)")
        ax.plot(t, ue, lw=1.6, label=f"U~_t (EMA, gamma={gcfg.gamma})")
        ax.axvline(row["start_step"], color="k", ls="--", lw=1, label=f"guidance starts, t={row['start_step']}")
        ax.set_xlim(len(u), 1)  # the chain runs from t = T down to 1
        ax.set_xlabel("diffusion step t (the chain runs right to left)")
        ax.set_ylabel("uniformity of softmax(-J / lambda)")
        ax.set_title(f"{row['scene']} ({'success' if row['success'] else 'no valid plan'})", fontsize=9)
        ax.legend(fontsize=7)
    fig.suptitle(f"U_t with and without EMA, K = {res['k']} ({res.get('card') or res.get('machine')}, "
                 f"commit {res.get('commit')})", fontsize=9)
    fig.tight_layout()
    fig.savefig(out / "figure2.png", dpi=120)
    print("wrote", out / "figure2.png")


if __name__ == "__main__":
    raise SystemExit(main())
