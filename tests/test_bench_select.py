"""bench_select.py's batch comparison: a chunk's selections here against a SelectPool, answers compared."""
import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import types

import numpy as np
from script_module import load

from socdiff_jax.check.random_scenes import random_configs, random_scene

bench_select = load("benchmarks/bench_select.py")


def test_batch_times_this_process_against_a_pool_with_the_same_answers():
    rng = np.random.default_rng(9)
    jobs = []
    for _ in range(3):
        a, b = random_configs(rng, 6), random_configs(rng, 6)
        jobs.append((random_scene(rng), np.linspace(a, b, 4, axis=1), rng.random(6)))
    p = types.SimpleNamespace(cfg=types.SimpleNamespace(max_checks=0, check_resolution_rad=0.2))
    out = bench_select.batch(p, jobs, [1], repeats=1)
    assert out["problems"] == 3 and out["here_s"] > 0 and out["all_same"]
    (pool,) = out["pools"]
    assert pool["workers"] == 1 and pool["same_answers"] and pool["median_s"] > 0 and pool["first_batch_s"] > 0
    assert len(out["answers"]) == 3 and all(len(x) == 3 for x in out["answers"])
