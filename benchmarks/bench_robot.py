"""Time FK, robot-box AABBs and batched IK on this CPU; writes benchmarks/results/robot_cpu.json."""
from __future__ import annotations

import argparse
import datetime
import json
import os
import pathlib
import time

import jax
import jax.numpy as jnp
import numpy as np

from socdiff_jax import provenance
from socdiff_jax.robot import geometry, ik, panda
from socdiff_jax.robot.kinematics import forward_kinematics, load_robot
from timing import time_calls

RESULTS = pathlib.Path(__file__).parent / "results" / "robot_cpu.json"


def _time(fn, *args, repeats: int) -> dict:
    """Compile (first call), then the median / min of `repeats` timed calls, in seconds."""
    t = time_calls(lambda: jax.block_until_ready(fn(*args)), repeats, warmup=1)
    return {"first_call_s": t.first_s, "median_s": t.median_s, "min_s": t.min_s, "repeats": repeats}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--K", type=int, default=500)
    parser.add_argument("--H", type=int, default=50)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--ik-poses", type=int, default=50)
    parser.add_argument("--out", type=pathlib.Path, default=RESULTS)
    args = parser.parse_args(argv)

    robot = load_robot()
    boxes = geometry.link_boxes(robot)
    rng = np.random.default_rng(0)
    lo, hi = panda.JOINT_LIMITS[:, 0], panda.JOINT_LIMITS[:, 1]
    qs = jnp.asarray(rng.uniform(lo, hi, (args.K * args.H, 7)), jnp.float32)
    n = args.K * args.H

    fk = jax.jit(jax.vmap(lambda q: forward_kinematics(robot, q)))
    aabb = jax.jit(jax.vmap(lambda q: geometry.link_box_aabbs(robot, boxes, q)))
    # Gradient of a scalar of all box AABBs: the shape of the guidance cost's backward pass.
    aabb_grad = jax.jit(jax.grad(lambda qs: sum(jnp.sum(a) for a in jax.vmap(lambda q: geometry.link_box_aabbs(robot, boxes, q))(qs))))
    out = {
        "machine": provenance.cpu_name(),
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "commit": provenance.commit(),
        "jax": jax.__version__,
        "load_average_at_start": list(os.getloadavg()),
        "configs": n,
        "fk_all_frames": _time(fk, qs, repeats=args.repeats),
        "link_box_aabbs": _time(aabb, qs, repeats=args.repeats),
        "link_box_aabbs_grad": _time(aabb_grad, qs, repeats=args.repeats),
    }
    for key in ("fk_all_frames", "link_box_aabbs", "link_box_aabbs_grad"):
        out[key]["us_per_config"] = 1e6 * out[key]["median_s"] / n
        print(key, out[key])

    q_goal = jnp.asarray(rng.uniform(lo, hi, (args.ik_poses, 7)), jnp.float32)
    T_goal = jax.vmap(lambda q: forward_kinematics(robot, q)[-1])(q_goal)
    for seeds in (64, 1000):
        key = jax.random.key(seeds)
        t = time.perf_counter()
        jax.block_until_ready(ik.solve_ik_jit(robot, T_goal[0], key, num_seeds=seeds))
        compile_s = time.perf_counter() - t
        times, solved, distinct = [], [], []
        for i in range(args.ik_poses if seeds == 64 else min(10, args.ik_poses)):
            t = time.perf_counter()
            res = ik.solve_ik_jit(robot, T_goal[i], jax.random.fold_in(key, i), num_seeds=seeds)
            jax.block_until_ready(res)
            times.append(time.perf_counter() - t)
            solved.append(bool(res.success[0]))
            distinct.append(int(res.num_solutions))
        out[f"ik_{seeds}_seeds"] = {
            "first_call_s": compile_s,
            "median_s_per_pose": float(np.median(times)),
            "min_s_per_pose": float(np.min(times)),
            "poses": len(times),
            "solved_fraction": float(np.mean(solved)),
            "median_distinct_solutions": float(np.median(distinct)),
        }
        print(f"ik_{seeds}_seeds", out[f"ik_{seeds}_seeds"])
    out["load_average_at_end"] = list(os.getloadavg())
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=2) + "\n")
    print("wrote", args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
