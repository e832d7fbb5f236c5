"""How much of the cost kernel's gradient pass `CostConfig.kernel_skip_dead` could skip (NOTES row 30, session 35).

Usage: python benchmarks/kernel_dead_blocks.py --set data/testsets/v2/global.h5 --out benchmarks/results/dead_X.json
    [--model DIR] [--n 8] [--k 500] [--steps 32] [--t 1,64,128,232]

The fused kernel runs one program per block of 128 robot-box rows (slices of 16 obstacle columns) and, inside it,
one iteration per guide and slice; with skip_dead an iteration whose pairs are all dead skips its gradient products.
This counts those iterations on the planner's own candidates: each problem is planned (the default planner,
respaced to --steps for speed here), and its K final candidates' robot boxes meet each guide's obstacles inflated
for step t as the kernel lays them out (`costs._robot_set`, `costs.guide_obstacles`, the kernel's block rows; padded
rows count as dead, as in the kernel). The final candidates stand for the chain's late x0_hat: early in the chain
the predicted trajectories collide more, so these fractions are upper bounds on what a whole chain could skip.
"""
from __future__ import annotations

import argparse
import json
import pathlib
import sys

import jax
import jax.numpy as jnp
import numpy as np

from socdiff_jax import costs as costs_lib
from socdiff_jax import costs_kernel, guidance
from socdiff_jax import evaluate as ev
from socdiff_jax import planner as planner_lib
from socdiff_jax.provenance import provenance
from socdiff_jax.scene import io

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import ab_common  # benchmarks/, beside this script

WIDTH = 16  # CostConfig.kernel_slice of the device runs


def dead_iterations(p, trajs: jax.Array, obstacles: costs_lib.ObstacleBoxes, t: int) -> tuple[int, int]:
    """(dead, all) (block, guide, slice) iterations of the kernel's gradient pass over K trajectories (K, H, 7)."""
    cfg = p.cfg.costs
    robot, boxes = p.robot, p.boxes
    idx = cfg.active()
    obs = costs_lib.guide_obstacles(obstacles, jnp.asarray(t, jnp.int32), cfg, idx)
    lo, hi = jax.vmap(lambda q: costs_lib._robot_boxes(robot, boxes, q, obstacles, cfg))(trajs)  # (K, H, L, 3)
    dead = total = 0
    for (kind, endpoints), pos in costs_lib._guide_groups(cfg, idx).items():
        o_lo, o_hi = costs_kernel.dead_obstacles(costs_lib._pick(obs.lo, pos), costs_lib._pick(obs.hi, pos), obs.mask)
        r_lo, r_hi = jax.vmap(lambda a, b, kind=kind, ends=endpoints: costs_lib._robot_set(a, b, kind, ends))(lo, hi)
        K, N = r_lo.shape[:2]
        BM = costs_kernel._block_rows(WIDTH)
        Np = -(-N // BM) * BM
        B = o_lo.shape[1]
        ns = max(1, -(-B // WIDTH))
        pad_r = ((0, 0), (0, Np - N), (0, 0))
        r_lo = jnp.pad(r_lo, pad_r, constant_values=costs_kernel._DEAD_LO).reshape(K, Np // BM, BM, 1, 1, 3)
        r_hi = jnp.pad(r_hi, pad_r, constant_values=costs_kernel._DEAD_HI).reshape(K, Np // BM, BM, 1, 1, 3)
        pad_o = ((0, 0), (0, ns * WIDTH - B), (0, 0))
        o_lo = jnp.pad(o_lo, pad_o, constant_values=costs_kernel._DEAD_LO).reshape(1, 1, 1, len(pos), ns * WIDTH, 3)
        o_hi = jnp.pad(o_hi, pad_o, constant_values=costs_kernel._DEAD_HI).reshape(1, 1, 1, len(pos), ns * WIDTH, 3)
        overlap = jnp.minimum(r_hi, o_hi) - jnp.maximum(r_lo, o_lo)
        live = jnp.all(overlap > 0, axis=-1)  # (K, blocks, BM, G', ns * W)
        live = live.reshape(*live.shape[:-1], ns, WIDTH).any(axis=(2, 5))  # (K, blocks, G', ns)
        dead += int(np.sum(~np.asarray(live)))
        total += int(live.size)
    return dead, total


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ab_common.add_problem_args(ap, n=8, steps=32)
    ap.add_argument("--t", default="1,64,128,232", help="steps whose inflated obstacles the candidates meet")
    a = ap.parse_args(argv)
    try:
        ts = [int(x) for x in a.t.split(",")]
    except ValueError:
        ap.error(f"--t must be a comma list of integers, got {a.t!r}")
    if a.n < 1 or a.k < 1 or any(t < 0 for t in ts):
        ap.error("--n and --k must be >= 1 and every --t >= 0")
    cfg = planner_lib.PlannerConfig(guidance=guidance.GuidanceConfig(K=a.k), obstacle_bucket=16, check_workers=0)
    p = planner_lib.Planner(model_dir=a.model, cfg=cfg)
    p = p.respaced(a.steps) if a.steps else p
    problems = ev.load_problems(a.set, a.n, select="spread")
    rows = []
    for i, spec in enumerate(problems):
        r = p.plan(spec, jax.random.fold_in(jax.random.PRNGKey(0), i))
        obstacles = p.obstacles(io.to_problem(spec).scene)
        row = {"scene_type": spec.scene_type, "success": bool(r.success), "by_t": {}}
        for t in ts:
            d, n = dead_iterations(p, jnp.asarray(r.candidates), obstacles, t)
            row["by_t"][str(t)] = {"dead": d, "iterations": n, "dead_fraction": d / n}
        rows.append(row)
        print(json.dumps({"problem": i, **row}), flush=True)
    summary = {str(t): float(np.mean([r["by_t"][str(t)]["dead_fraction"] for r in rows])) for t in ts}
    res = dict(provenance(), set=a.set, n=len(problems), k=a.k, chain_steps=a.steps or int(p.schedule.T),
               slice_width=WIDTH, block_rows=costs_kernel._block_rows(WIDTH), rows=rows,
               mean_dead_fraction_by_t=summary)
    out = pathlib.Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=1, default=str))
    print(json.dumps({"mean_dead_fraction_by_t": summary}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
