"""Time one expert-data shard (`socdiff data generate`, one worker) and fingerprint what it stored.

Usage: python benchmarks/bench_datagen.py [--scenes dresser --n 32 --seed 9] [--src TREE] --out FILE.json
--src runs another checkout's package (e.g. a `git worktree` of an older commit) with the same
settings, so a change to the experts can be timed against the code before it and its stored
trajectories compared bit for bit (the `sha256` of the shard's solution arrays).
"""
from __future__ import annotations

import argparse
import hashlib
import json
import os
import pathlib
import subprocess
import sys
import tempfile
import time

import h5py
import numpy as np

from socdiff_jax.provenance import provenance


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", default="dresser")
    ap.add_argument("--n", type=int, default=32)
    ap.add_argument("--seed", type=int, default=9)
    ap.add_argument("--hybrid-expert", default="planned")
    ap.add_argument("--src", default=str(pathlib.Path(__file__).resolve().parents[1]), help="checkout to run")
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    src = pathlib.Path(a.src).resolve()
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [sys.executable, "-m", "socdiff_jax", "data", "generate", "--scenes", a.scenes, "--n", str(a.n),
               "--workers", "1", "--out", tmp + "/run", "--seed", str(a.seed), "--shard-size", str(a.n),
               "--per-scene", "16", "--hybrid-expert", a.hybrid_expert, "--no-merge"]
        env = dict(os.environ, PYTHONPATH=str(src), JAX_PLATFORMS="cpu")
        t0, c0 = time.perf_counter(), os.times()
        r = subprocess.run(cmd, cwd=src, env=env, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        c1 = os.times()
        if r.returncode != 0:
            print(r.stderr[-2000:], file=sys.stderr)
            return r.returncode
        (shard,) = pathlib.Path(tmp, "run", "shards").glob("*.h5")
        h = hashlib.sha256()
        counts = {}
        with h5py.File(shard) as f:
            for k in ("global_solutions", "hybrid_solutions", "global_success", "hybrid_success"):
                h.update(np.ascontiguousarray(f[k]).tobytes())
            counts = {k: int(np.sum(f[k])) for k in ("global_success", "hybrid_success")}
            counts["problems"] = int(f["global_success"].shape[0])
    src_commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=src, capture_output=True, text=True).stdout.strip()
    res = dict(provenance(), src=str(src), src_commit=src_commit, scenes=a.scenes, n=a.n, seed=a.seed,
               hybrid_expert=a.hybrid_expert, wall_s=wall, child_cpu_s=(c1.children_user + c1.children_system)
               - (c0.children_user + c0.children_system), load_average=list(os.getloadavg()), sha256=h.hexdigest(), **counts)
    pathlib.Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    pathlib.Path(a.out).write_text(json.dumps(res, indent=1) + "\n")
    print(json.dumps({k: res[k] for k in ("src_commit", "wall_s", "child_cpu_s", "sha256", "problems",
                                          "global_success", "hybrid_success")}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
