"""Benchmark of the twelve AABB costs: value and value+gradient for K samples, vmapped and jitted.

Usage: python benchmarks/bench_costs.py [--out benchmarks/results/costs_cpu.json] [--K 500] [--frames world,oriented]
Runs unchanged on CPU or GPU (whatever JAX picks); prints a one-line summary. Each case also records the compiled
program's temporary memory (XLA's memory_analysis; None where the backend gives none).
"""
from __future__ import annotations

import argparse
import datetime
import functools
import json
import os
import pathlib

import jax
import jax.numpy as jnp
import numpy as np

from socdiff_jax.provenance import commit, machine
from socdiff_jax import costs, transforms
from socdiff_jax.robot import geometry, kinematics, panda
from timing import time_calls


def _guide_grad(cost_and_total):
    """(trajs, obs, t, cfg, robot, boxes) -> ((K,) C_i, (K,) J, (K, H, 7) dC_i/dq) of a one-trajectory
    cost_and_total(q, obs, t, cfg, robot, boxes) -> (C_i, J), vmapped over the K trajectories."""
    def fn(trajs, obs, t, cfg, robot, boxes):
        f = jax.value_and_grad(lambda q: cost_and_total(q, obs, t, cfg, robot, boxes), has_aux=True)
        (c, J), g = jax.vmap(f)(trajs)
        return c, J, g
    return fn


def _single_guide(i: int):
    """Guide i alone with J beside it (costs.guide_cost_and_total, mode single:I's cost)."""
    return _guide_grad(functools.partial(costs.guide_cost_and_total, i))


def _onehot_guide(i: int):
    """The same from all twelve volumes, guide i picked by a one-hot dot and J combined from them
    (`costs.picked_cost_and_total`, the ensemble's path, which mode single:I took before session 36; XLA's path
    whatever the kernel)."""
    return _guide_grad(lambda q, *rest: costs.picked_cost_and_total(jnp.asarray(i), q, *rest))


def fixture(K: int, H: int, B: int, seed: int = 0):
    """K trajectories near NEUTRAL and B obstacle boxes around the workspace (most overlap some samples), each
    also given a random orientation (rot, half: what obstacle_frame "oriented" reads; the world costs ignore it)."""
    rng = np.random.default_rng(seed)
    a = panda.NEUTRAL + rng.uniform(-0.6, 0.6, (K, 1, 7))
    b = panda.NEUTRAL + rng.uniform(-0.6, 0.6, (K, 1, 7))
    s = np.linspace(0, 1, H)[None, :, None]
    trajs = (1 - s) * a + s * b + 0.05 * rng.standard_normal((K, H, 7))
    c = rng.uniform([0.2, -0.6, 0.0], [0.8, 0.6, 0.8], (B, 3))
    d = rng.uniform(0.05, 0.3, (B, 3))
    rot = transforms.quat_to_rotmat(rng.standard_normal((B, 4)))  # normalised there (w, x, y, z)
    obs = costs.ObstacleBoxes(lo=jnp.asarray(c - d / 2, jnp.float32), hi=jnp.asarray(c + d / 2, jnp.float32),
                              mask=jnp.asarray(np.arange(B) < B - 2),  # two padded entries
                              rot=jnp.asarray(rot, jnp.float32), half=jnp.asarray(d / 2, jnp.float32))
    return jnp.asarray(trajs, jnp.float32), obs


def timeit(fn, args, repeats: int) -> dict:
    """Compile and first run timed apart, one more warm-up call, then `repeats` timed calls."""
    t = time_calls(lambda: jax.block_until_ready(fn(*args)), repeats, warmup=2)
    try:
        temp = int(fn.lower(*args).compile().memory_analysis().temp_size_in_bytes)
    except Exception:  # noqa: BLE001  (a backend without memory analysis)
        temp = None
    return {"median_s": t.median_s, "min_s": t.min_s, "repeats": repeats, "compile_and_first_s": t.first_s,
            "temp_bytes": temp}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default=str(pathlib.Path(__file__).parent / "results" / "costs_cpu.json"))
    p.add_argument("--K", default="500", help="samples, comma list (P problems x K = 500 is P * 500)")
    p.add_argument("--H", type=int, default=50)
    p.add_argument("--B", default="40", help="obstacle slots, comma list")
    p.add_argument("--kernels", default="xla", help="comma list of CostConfig.kernel values (xla, pallas, interpret)")
    p.add_argument("--frames", default="world", help="comma list of CostConfig.obstacle_frame values (world, oriented;"
                   " oriented takes XLA's path whatever the kernel)")
    p.add_argument("--tag", default="", help="a label kept in the output (e.g. which form of the code ran)")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--single", type=int, default=None, metavar="I",
                   help="also time guide I's cost and gradient alone (guidance mode single:I, with J beside it) "
                        "against all twelve volumes with guide I picked by a one-hot (the path it replaced)")
    args = p.parse_args(argv)
    if args.single is not None and not 0 <= args.single < costs.NUM_GUIDES:
        p.error(f"--single: a guide index 0..{costs.NUM_GUIDES - 1}, got {args.single}")
    frames = args.frames.split(",")
    bad = [f for f in frames if f not in costs.OBSTACLE_FRAMES]
    if bad:
        p.error(f"--frames: unknown {bad} {costs.OBSTACLE_FRAMES}")

    robot = kinematics.load_robot(jnp.float32)
    boxes = geometry.link_boxes(robot)
    t = jnp.asarray(120, jnp.int32)
    Ks = [int(k) for k in str(args.K).split(",")]
    Bs = [int(b) for b in str(args.B).split(",")]
    kernels = args.kernels.split(",")
    results, checks = {}, {}
    for K in Ks:
        for B in Bs:
            trajs, obs = fixture(K, args.H, B)
            ref, single_out = None, {}  # single_out: the single-guide cases' outputs by kernel, and the one-hot pick's
            for kernel, frame in [(k, f) for f in frames for k in kernels if f == "world" or k == "xla"]:
                cfg = costs.CostConfig(kernel=kernel, obstacle_frame=frame)
                cases = {"value_paper": (cfg, costs.batched_sum_of_costs),
                         "value_and_grad_paper": (cfg, costs.batched_value_and_gradient)}
                if kernel == "xla" and frame == "world" and K == Ks[0] and B == Bs[0]:
                    cases["value_and_grad_edmp_normalised"] = (costs.CostConfig.edmp(), costs.batched_value_and_gradient)
                    cases["all_costs"] = (costs.CostConfig.paper_default(), costs.batched_costs)
                if args.single is not None:
                    cases[f"value_and_grad_single_guide_{args.single}"] = (cfg, _single_guide(args.single))
                    if kernel == kernels[0]:
                        cases[f"value_and_grad_single_guide_{args.single}_onehot"] = (cfg, _onehot_guide(args.single))
                for name, (c, fn) in cases.items():
                    jf = jax.jit(lambda x, o, tt, fn=fn, c=c: fn(x, o, tt, c, robot, boxes))
                    key = name if len(Ks) == len(Bs) == len(kernels) == 1 else f"{name}/{kernel}/K{K}/B{B}"
                    key += "" if len(frames) == 1 else f"/{frame}"
                    try:
                        results[key] = timeit(jf, (trajs, obs, t), args.repeats)
                    except Exception as e:  # a kernel that does not compile here: recorded, not fatal
                        results[key] = {"error": f"{type(e).__name__}: {str(e)[:2000]}"}
                        print(f"{key}: {results[key]['error'][:600]}", flush=True)
                        break
                    if name.startswith("value_and_grad_single_guide_") and frame == "world":
                        single_out["onehot" if name.endswith("_onehot") else kernel] = jf(trajs, obs, t)  # compiled above
                    if name == "value_and_grad_paper" and frame == frames[0]:
                        a, b = jf(trajs, obs, t), jf(trajs, obs, t)
                        same = all(bool(np.array_equal(np.asarray(x), np.asarray(y))) for x, y in zip(a, b))
                        chk = {"bit_identical_rerun": same}
                        if ref is None:
                            ref = a
                        else:  # against the first kernel listed (the reference when it is xla)
                            chk["max_rel_value_diff"] = float(np.max(np.abs(np.asarray(a[0]) - np.asarray(ref[0]))
                                                                     / np.maximum(np.abs(np.asarray(ref[0])), 1e-12)))
                            scale = float(np.max(np.abs(np.asarray(ref[1]))))
                            chk["max_grad_diff_over_max_grad"] = float(np.max(np.abs(np.asarray(a[1]) - np.asarray(ref[1])))
                                                                       / max(scale, 1e-12))
                        checks[f"{kernel}/K{K}/B{B}"] = chk
                one, onehot = single_out.get(kernel), single_out.get("onehot")
                if one is not None and onehot is not None:  # the one guide's cost against the one-hot pick
                    scale = float(np.max(np.abs(np.asarray(onehot[2]))))
                    checks[f"single_guide_{args.single}/{kernel}/K{K}/B{B}"] = {
                        "max_rel_cost_diff": float(np.max(np.abs(np.asarray(one[0]) - np.asarray(onehot[0]))
                                                          / np.maximum(np.abs(np.asarray(onehot[0])), 1e-12))),
                        "max_grad_diff_over_max_grad": float(np.max(np.abs(np.asarray(one[2]) - np.asarray(onehot[2])))
                                                             / max(scale, 1e-12)),
                        "samples_with_guide_overlap": int(np.sum(np.asarray(onehot[0]) > 0))}
    # sanity: the fixture overlaps (else the benchmark would time a trivial case)
    trajs, obs = fixture(Ks[0], args.H, Bs[0])
    J = np.asarray(jax.jit(lambda x, o, tt: costs.batched_sum_of_costs(x, o, tt, costs.CostConfig(), robot, boxes))(trajs, obs, t))
    try:
        load = os.getloadavg()[0]
    except OSError:
        load = None
    out = {
        "machine": machine(),
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "commit": commit(),
        "tag": args.tag,
        "costs_module": costs.__file__,
        "jax": jax.__version__,
        "backend": jax.default_backend(),
        "shape": {"K": Ks if len(Ks) > 1 else Ks[0], "H": args.H, "L": boxes.num_boxes,
                  "B": Bs if len(Bs) > 1 else Bs[0], "guides": costs.NUM_GUIDES, "t": int(t), "kernels": kernels,
                  "frames": frames},
        "load_average_1min": load,
        "fraction_samples_with_overlap": float(np.mean(J > 0)),
        "results": results,
        "checks": checks,
    }
    path = pathlib.Path(args.out)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=2) + "\n")
    summary = ", ".join(f"{k} {v['median_s'] * 1e3:.2f} ms" for k, v in results.items() if "median_s" in v)
    print(f"bench_costs [{out['machine']}] H={args.H}: {summary} -> {path}")
    print("checks", json.dumps(checks))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
