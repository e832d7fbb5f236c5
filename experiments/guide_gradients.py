"""How hard does each of the twelve guides push a collision-free expert trajectory, by scene family and step?

The guidance step is tau_t <- tau_t - w dJ(tau0_hat) (w = 0.1, model space). Near the start step (t about 230)
EDMP's swept-volume guides give every obstacle side at least 0.4 m (expansions A and B: a dresser's thin
walls and drawer boards become 0.4 m slabs), so even a valid trajectory overlaps them. This evaluates, on each test problem's own expert solution (collision-free under the
mesh check by construction of the set), every guide's raw cost C_i and the norm of its gradient in the
planner's model space (normalised joints; the chain rule of unnormalize included), at a few steps t, and
summarises them per scene family. A large gradient on a valid trajectory is guidance that moves it anyway.

  python experiments/guide_gradients.py --set both --per-family 8 --steps 228,128,32,1 \
      --out experiments/results/guide_gradients
"""
from __future__ import annotations

import argparse
import json
import pathlib
import sys

import jax
import jax.numpy as jnp
import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from socdiff_jax import costs as costs_lib
from socdiff_jax import diffusion
from socdiff_jax import evaluate as ev
from socdiff_jax.data import testsets
from socdiff_jax.provenance import cited, provenance
from socdiff_jax.robot import geometry
from socdiff_jax.robot.kinematics import load_robot
from socdiff_jax.scene import io

FAMILIES = ("tabletop", "cubby", "merged_cubby", "dresser")


def guide_terms(traj_rad: np.ndarray, scene, steps: list[int], cfg, robot, boxes) -> dict:
    """{t: (C (G,), ||dC_i/dx|| (G,), ||dJ/dx|| ())} for one radian trajectory (H, 7), x its model-space form."""
    obstacles = costs_lib.compact_obstacles(costs_lib.obstacle_aabbs(scene))
    x = diffusion.normalize(jnp.asarray(traj_rad, jnp.float32))
    out = {}
    for t in steps:
        tt = jnp.asarray(t, jnp.int32)
        per = lambda xx, tt=tt: costs_lib.all_costs(diffusion.unnormalize(xx), obstacles, tt, cfg, robot, boxes)
        C = per(x)
        Jg = jax.jacrev(per)(x)  # (G, H, 7)
        norms = jnp.sqrt(jnp.sum(Jg**2, axis=(1, 2)))
        total = jnp.sqrt(jnp.sum(jnp.sum(Jg, axis=0) ** 2))
        out[t] = (np.asarray(C), np.asarray(norms), float(total))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--set", default="both")
    ap.add_argument("--testsets-dir", default=str(ROOT / "data" / "testsets" / "v2"))
    ap.add_argument("--per-family", type=int, default=8, help="problems per scene family (the first of each)")
    ap.add_argument("--steps", default="228,128,32,1")
    ap.add_argument("--out", type=pathlib.Path, default=ROOT / "experiments" / "results" / "guide_gradients")
    a = ap.parse_args(argv)
    if a.per_family < 1:
        raise SystemExit("--per-family must be at least 1")
    steps = [int(s) for s in a.steps.split(",") if s]
    path = pathlib.Path(a.testsets_dir) / f"{a.set}.h5"
    if not path.is_file():
        raise SystemExit(f"{path}: no such test set")
    arrays = testsets.read_set(path)
    specs = ev.load_problems(path)
    # the expert solution of each problem: the global one where the global expert solved it, else hybrid's
    sol = np.where(np.asarray(arrays["global_success"], bool)[:, None, None], arrays["global_solutions"],
                   arrays["hybrid_solutions"])
    cfg = costs_lib.CostConfig.paper_default()
    robot = load_robot()
    boxes = geometry.link_boxes(robot)
    names = [f"{g.kind}{g.guide_id}" for g in cfg.guides]
    rows = []
    for fam in FAMILIES:
        idx = [i for i, s in enumerate(specs) if s.scene_type == fam][: a.per_family]
        for i in idx:
            terms = guide_terms(sol[i], io.to_problem(specs[i]).scene, steps, cfg, robot, boxes)
            for t, (C, norms, total) in terms.items():
                rows.append({"index": i, "scene_type": fam, "t": t, "J": float(C.sum()), "grad_norm": total,
                             "guide_costs": C.tolist(), "guide_grad_norms": norms.tolist()})
    summary = {}
    for fam in FAMILIES:
        for t in steps:
            rs = [r for r in rows if r["scene_type"] == fam and r["t"] == t]
            if rs:
                g = np.array([r["guide_grad_norms"] for r in rs])
                summary[f"{fam}/{t}"] = {"n": len(rs), "median_J": float(np.median([r["J"] for r in rs])),
                                         "median_grad_norm": float(np.median([r["grad_norm"] for r in rs])),
                                         "median_guide_grad_norms": np.median(g, axis=0).tolist()}
    a.out.mkdir(parents=True, exist_ok=True)
    res = {**provenance(), "set": cited(path, ROOT),
           "steps": steps, "guides": names, "per_family": a.per_family, "summary": summary, "rows": rows}
    (a.out / "guide_gradients.json").write_text(json.dumps(res, indent=1) + "\n")
    lines = [f"# Guide gradients on expert trajectories ({a.set}, {a.per_family} per family)", "",
             ("Generated by `experiments/guide_gradients.py`. Each problem's own collision-free expert solution; "
              "J = the paper's sum of the twelve raw volumes (m^3) at step t (the schedules of clearance and "
              "expansion depend on t); gradient norms in the planner's model space (normalised joints), where "
              "one guidance step moves tau_t by w = 0.1 times the gradient. Medians over the problems."), "",
             "| family | t | n | median J | median norm of dJ/dx | median norm of each guide's gradient ("
             + ", ".join(names) + ") |", "|---|---|---|---|---|---|"]
    for key, s in summary.items():
        fam, t = key.split("/")
        lines.append(f"| {fam} | {t} | {s['n']} | {s['median_J']:.3g} | {s['median_grad_norm']:.3g} | "
                     + ", ".join(f"{v:.2g}" for v in s["median_guide_grad_norms"]) + " |")
    (a.out / "guide_gradients.md").write_text("\n".join(lines) + "\n")
    print((a.out / "guide_gradients.md").read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
