"""A/B of two `check.select` implementations: this tree's against the one at another commit, on the same jobs,
alternated, with their answers compared to this process's: their `SelectPool`s, or with `--here` their
`select_candidate` in this process (one checker a scene, built before the timing).

Usage: python benchmarks/ab_select_pool.py --out benchmarks/results/ab_select_pool_X.json [--old-commit 70b211f]
    [--workers 2] [--jobs 8] [--k 500] [--rounds 4] [--here]

The old `socdiff_jax/check/select.py` is taken from git (`git show COMMIT:...`) into a temporary folder and
imported as its own module beside this tree's package; both run `select_candidate` over the same random
scenes and (K, 50, 7) candidates (`make_jobs`: solved, mixed and mostly colliding jobs in turn). Each round times one batch through each pool in turn, so that a slow
moment of the machine falls on both. The answers of every batch must equal this process's.
"""
from __future__ import annotations

import argparse
import importlib.util
import json
import pathlib
import subprocess
import sys
import tempfile
import time

import numpy as np

from socdiff_jax.check import MeshChecker
from socdiff_jax.check import select as check_select
from socdiff_jax.check.random_scenes import random_configs, random_scene
from socdiff_jax.provenance import provenance

ROOT = pathlib.Path(__file__).resolve().parents[1]


def old_module(commit: str, folder: pathlib.Path):
    """check/select.py at `commit`, imported as the module `old_select` from `folder` (on sys.path, so that a
    spawned worker of that implementation can import it too)."""
    src = subprocess.run(["git", "-C", str(ROOT), "show", f"{commit}:socdiff_jax/check/select.py"],
                         capture_output=True, text=True, check=True).stdout
    (folder / "old_select.py").write_text(src)
    sys.path.insert(0, str(folder))
    spec = importlib.util.spec_from_file_location("old_select", folder / "old_select.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["old_select"] = mod
    spec.loader.exec_module(mod)
    return mod


class _Here:
    """A pool's `select` and `close` over a module's `select_candidate` in this process (--here)."""

    def __init__(self, module, checkers: list):
        self.module, self.checkers = module, checkers

    def select(self, jobs: list) -> list:
        return [self.module.select_candidate(lambda c=c: c, t, cost) for c, (_, t, cost) in zip(self.checkers, jobs)]

    def close(self) -> None:
        pass


def make_jobs(n: int, k: int, seed: int = 0) -> list:
    """n jobs of k candidates (H = 50) in random scenes, three kinds in turn: near a collision-free configuration
    (the first candidate passes: a solved plan's selection), a straight line between random configurations with a
    little noise (some pass), and the same with much noise (most collide, so most of the K are checked)."""
    rng = np.random.default_rng(seed)
    jobs = []
    for j in range(n):
        scene = random_scene(rng)
        if j % 3 == 0:
            checker = MeshChecker(scene)
            q = next(c for c in random_configs(rng, 256) if checker.configs_valid(c[None])[0])
            trajs = np.repeat(q[None, None], k, 0).repeat(50, 1) + rng.normal(0, 0.002, (k, 50, 7))
        else:
            a, b = random_configs(rng, 2)
            trajs = np.linspace(a, b, 50)[None] + rng.normal(0, 0.4 if j % 3 == 2 else 0.05, (k, 50, 7))
        jobs.append((scene, trajs, rng.random(k)))
    return jobs


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--old-commit", default="70b211f", help="the other implementation's commit (default: "
                    "session 32's multiprocessing pool)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--jobs", type=int, default=8)
    ap.add_argument("--k", type=int, default=500)
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--here", action="store_true", help="time select_candidate in this process, not the pools")
    a = ap.parse_args(argv)
    if a.workers < 1 or a.jobs < 1 or a.k < 1 or a.rounds < 1:
        ap.error("--workers, --jobs, --k and --rounds must be >= 1")
    jobs = make_jobs(a.jobs, a.k)
    here_s = []
    for _ in range(2):
        t0 = time.perf_counter()
        want = [check_select.select_candidate(lambda s=s: MeshChecker(s), t, c) for s, t, c in jobs]
        here_s.append(time.perf_counter() - t0)
    with tempfile.TemporaryDirectory() as tmp:
        old = old_module(a.old_commit, pathlib.Path(tmp))
        if a.here:
            checkers = [MeshChecker(s) for s, _, _ in jobs]
            pools = {"old": _Here(old, checkers), "new": _Here(check_select, checkers)}
        else:
            pools = {"old": old.SelectPool(a.workers), "new": check_select.SelectPool(a.workers)}
        times: dict = {name: [] for name in pools}
        same = True
        try:
            for pool in pools.values():
                same &= pool.select(jobs) == want  # starts the workers
            for _ in range(a.rounds):
                for name, pool in pools.items():
                    t0 = time.perf_counter()
                    same &= pool.select(jobs) == want
                    times[name].append(time.perf_counter() - t0)
        finally:
            for pool in pools.values():
                pool.close()
    res = dict(provenance(), old_commit=a.old_commit, mode="here" if a.here else "pools", workers=a.workers, jobs=a.jobs, k=a.k, rounds=a.rounds,
               here_s=min(here_s), seconds=times, median_s={n: float(np.median(t)) for n, t in times.items()},
               checked=[w[2] for w in want], same_answers=bool(same))
    res["new_over_old"] = res["median_s"]["old"] / res["median_s"]["new"]
    pathlib.Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    pathlib.Path(a.out).write_text(json.dumps(res, indent=1))
    print(json.dumps({k: res[k] for k in ("here_s", "median_s", "new_over_old", "same_answers")}))
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
