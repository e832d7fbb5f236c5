"""What a plan does before its chain (`Planner.plan` up to the chain's launch), part by part.

Usage: python benchmarks/bench_goal.py --set data/testsets/v2/global.h5 --out benchmarks/results/goal_X.json
    [--n 4] [--repeats 5] [--ik-device default,cpu] [--model DIR]

`PlanResult.timings["ik"]` of a plan is everything before the chain: the spec's arrays as a Problem
(`io.problem_arrays` since session 31, host arrays; `io.to_problem`'s device arrays before), the obstacles' AABBs (`Planner.obstacles`), then `Planner.goal`: the LM solve over the IK seeds
(`ik.solve_ik_jit`), the IV filter, the scene's MuJoCo model (`MeshChecker`, kept for the final check) and the mesh
filter and pick (`Planner._pick_goal`). Since session 33 the stage runs the solve and the IV filter (with the
target's transform) as one compiled program (`Planner._ik_one`, NOTES row 29); the parts still time them apart.
Session 31 found that moving the solve to the CPU left an H200's stage at
70 ms (NOTES row 24): this bench times each part alone (median of --repeats after a warm-up, each part's device
work waited for), and the whole stage as `plan` runs it, for each --ik-device. Parts do not add up to the stage
exactly: each is timed alone, with its inputs ready.
"""
from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from socdiff_jax import evaluate as ev
from socdiff_jax import guidance, transforms
from socdiff_jax import planner as planner_lib
from socdiff_jax.provenance import provenance
from socdiff_jax.robot import ik

#: The parts timed, in the order `plan` runs them.
PARTS = ("problem", "obstacles", "ik_solve", "iv", "checker", "pick", "stage")


def _median_s(fn, repeats: int) -> float:
    fn()  # warm: compiles, caches
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def time_parts(p: planner_lib.Planner, spec, key, repeats: int) -> dict:
    """Each part of the pre-chain stage for one problem spec -> {part: median seconds}."""
    prob = p._as_problem(spec)
    obstacles = p.obstacles(prob.scene)
    dev, robot = p._ik_placement()
    key_ik = jax.random.split(key)[0]
    with planner_lib._on_device(dev):
        k, obs = planner_lib._put((key_ik, obstacles), dev)
        R = transforms.quat_to_rotmat(jnp.asarray(prob.goal_quat))
        T_target = transforms.make_transform(R, jnp.asarray(prob.goal_position))
        res = ik.solve_ik_jit(robot, T_target, k, num_seeds=p.cfg.ik_seeds)
        q = jnp.asarray(res.q)

        def solve():
            return ik.solve_ik_jit(robot, T_target, k, num_seeds=p.cfg.ik_seeds).q

        def iv():
            return p._ik_iv(q, obs)

        parts = {"ik_solve": _median_s(solve, repeats), "iv": _median_s(iv, repeats)}
        iv_np = np.asarray(p._ik_iv(q, obs), np.float64)
    q_np, ok_np = np.asarray(res.q, np.float64), np.asarray(res.success & res.distinct)

    def checker():
        p._checkers = {}
        return p._checker(prob.scene).model.ngeom

    def pick():  # the scene's model already built, as `goal` finds it after its first use
        return p._pick_goal(prob, q_np, ok_np, iv_np)[0]

    def stage():  # as `plan` runs it before the chain
        p._checkers = {}
        pr = p._as_problem(spec)
        return p.goal(pr, key_ik, p.obstacles(pr.scene))[0]

    parts["problem"] = _median_s(lambda: p._as_problem(spec).start, repeats)
    parts["obstacles"] = _median_s(lambda: p.obstacles(prob.scene).lo, repeats)
    parts["checker"] = _median_s(checker, repeats)
    p._checkers = {}
    p._checker(prob.scene)
    parts["pick"] = _median_s(pick, repeats)
    parts["stage"] = _median_s(stage, repeats)
    return {name: parts[name] for name in PARTS}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--set", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--model", default=None)
    ap.add_argument("--n", type=int, default=4)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--ik-device", default="default", help="comma-separated PlannerConfig.ik_device values")
    a = ap.parse_args(argv)
    if a.n < 1 or a.repeats < 1:
        ap.error("--n and --repeats must be >= 1")
    devices = [d for d in a.ik_device.split(",") if d]
    bad = [d for d in devices if d not in planner_lib.IK_DEVICES]
    if bad or not devices:
        ap.error(f"--ik-device: each of {planner_lib.IK_DEVICES}, got {a.ik_device!r}")
    specs = ev.load_problems(a.set, a.n, select="spread")
    base = planner_lib.Planner(model_dir=a.model, cfg=planner_lib.PlannerConfig(
        guidance=guidance.GuidanceConfig(K=8), obstacle_bucket=16))
    rows = []
    for dev in devices:
        p = planner_lib.Planner(model=base.model, cfg=planner_lib.PlannerConfig(
            guidance=guidance.GuidanceConfig(K=8), obstacle_bucket=16, ik_device=dev))
        for i, spec in enumerate(specs):
            parts = time_parts(p, spec, jax.random.PRNGKey(i), a.repeats)
            rows.append({"ik_device": dev, "scene": ev._scene_label(spec), "index": i, "seconds": parts})
            print(json.dumps({"ik_device": dev, "scene": rows[-1]["scene"]}
                             | {k: round(v * 1e3, 2) for k, v in parts.items()}), flush=True)
    medians = {dev: {part: float(np.median([r["seconds"][part] for r in rows if r["ik_device"] == dev]))
                     for part in PARTS} for dev in devices}
    res = dict(provenance(), set=a.set, n=a.n, repeats=a.repeats, ik_seeds=base.cfg.ik_seeds,
               devices=[str(d) for d in jax.devices()], cores=os.cpu_count(), parts=list(PARTS), rows=rows,
               median_s=medians)
    out = pathlib.Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=1, default=str))
    print(json.dumps({"median_ms": {d: {k: round(v * 1e3, 2) for k, v in m.items()} for d, m in medians.items()}}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
