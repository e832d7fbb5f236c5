"""Which Panda self-collision pairs ever touch: MoveIt's "never in collision" test, measured with MuJoCo (#4).

The mesh check (`socdiff_jax.check.mujoco_model`) collides every link pair M-pi-nets checks. MJX has no broad
phase and compiles one collision function per distinct mesh pair, so pairs that cannot touch still cost it
compile time and run time. This script counts, per candidate pair, the configurations in which the pair
penetrates, over (a) configurations drawn uniformly inside the joint limits and (b) waypoints of expert
trajectories (`--traj`, e.g. a device harvest), and lists the pairs never seen touching
(`mujoco_model.NEVER_TOUCHING_SELF_PAIRS` is that list).

Usage: python benchmarks/self_collision_pairs.py [--uniform 300000] [--traj .devdata/X.npz --traj-n 200000]
       [--out benchmarks/results/self_collision_pairs_cpu_<date>.json]
"""
from __future__ import annotations

import argparse
import collections
import json
import pathlib
import sys
import time

import mujoco
import numpy as np
from tqdm import tqdm

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from socdiff_jax import provenance
from socdiff_jax.check import mujoco_model
from socdiff_jax.robot import panda


def candidate_pairs(m: mujoco.MjModel) -> list[tuple[str, str]]:
    """Robot geom pairs MuJoCo's collision filter admits (contype/conaffinity, excludes, welds), sorted by name."""
    names = mujoco_model.geom_names(m)
    excluded = {frozenset(divmod(int(sig), 1 << 16)) for sig in m.exclude_signature}  # (body1 << 16) + body2
    out = []
    for g1 in range(m.ngeom):
        for g2 in range(g1 + 1, m.ngeom):
            b1, b2 = int(m.geom_bodyid[g1]), int(m.geom_bodyid[g2])
            admitted = (m.geom_contype[g1] & m.geom_conaffinity[g2]) or (m.geom_contype[g2] & m.geom_conaffinity[g1])
            if admitted and frozenset((b1, b2)) not in excluded and m.body_weldid[b1] != m.body_weldid[b2]:
                out.append(tuple(sorted((names[g1], names[g2]))))
    return sorted(out)


def count_touching(m: mujoco.MjModel, qs: np.ndarray, desc: str) -> collections.Counter:
    """Per name pair: configurations (rows of qs (N, 7)) in which that pair penetrates."""
    d = mujoco.MjData(m)
    names = mujoco_model.geom_names(m)
    cnt = collections.Counter()
    for q in tqdm(qs, desc=desc, mininterval=5.0):
        d.qpos[:7] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_collision(m, d)
        seen = {tuple(sorted((names[c.geom1], names[c.geom2]))) for c in d.contact[:d.ncon] if c.dist < 0}
        cnt.update(seen)
    return cnt


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--uniform", type=int, default=300_000, help="configurations drawn uniformly in the limits")
    ap.add_argument("--traj", action="append", default=[], help="trajectory file(s) (compact archive or .npz)")
    ap.add_argument("--traj-n", type=int, default=200_000, help="waypoints drawn from the trajectory files")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--simplified", action="store_true", help="the capped hulls (MJX's model) instead of full ones")
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    if a.uniform < 0 or a.traj_n < 0:
        ap.error("--uniform and --traj-n must be >= 0")
    m = mujoco_model.robot_model(simplified=a.simplified)
    pairs = candidate_pairs(m)
    rng = np.random.default_rng(a.seed)
    sources = {"uniform": rng.uniform(panda.JOINT_LIMITS[:, 0], panda.JOINT_LIMITS[:, 1], (a.uniform, panda.DOF))}
    if a.traj:
        from socdiff_jax.data import archive
        wps = np.concatenate([np.asarray(v, np.float64).reshape(-1, panda.DOF)
                              for p in a.traj for v in archive.load_trajectories(p).values()])
        sources["expert_waypoints"] = wps[rng.choice(len(wps), min(a.traj_n, len(wps)), replace=False)]
    t0 = time.perf_counter()
    counts = {k: count_touching(m, qs, k) for k, qs in sources.items()}
    never = [p for p in pairs if all(c.get(p, 0) == 0 for c in counts.values())]
    result = {
        **provenance.provenance(),
        "simplified_hulls": a.simplified,
        "configurations": {k: len(v) for k, v in sources.items()},
        "trajectory_files": a.traj,
        "seconds": time.perf_counter() - t0,
        "candidate_pairs": len(pairs),
        "touching": {f"{p[0]}|{p[1]}": {k: int(c.get(p, 0)) for k, c in counts.items()} for p in pairs},
        "never_touching": [list(p) for p in never],
    }
    print(f"{len(pairs)} candidate pairs; never touching in {result['configurations']}: {len(never)}")
    for p in never:
        print("  ", *p)
    if a.out:
        pathlib.Path(a.out).parent.mkdir(parents=True, exist_ok=True)
        pathlib.Path(a.out).write_text(json.dumps(result, indent=1) + "\n")
        print("wrote", a.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
