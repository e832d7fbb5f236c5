"""Memory: evaluating many problems in one process holds steady memory (resident set size).

Each evaluated problem builds a MuJoCo model for its scene, checks the trajectory, scores it and
writes a chunk file; a leak in any of those grows VmRSS linearly. The CI test evaluates 150
problems after a warm-up; the slow one evaluates 5,400 (the three test sets' size) and checks
that the RSS of the last blocks is no higher than after the first block (plus a margin).
Set SOCDIFF_MEMORY_N to run the slow one on fewer problems.
"""
from __future__ import annotations

import gc
import os

import jax
import pytest

from . import _jobs


def rss_mb() -> float:
    """Current resident set size of this process, MiB (VmRSS, not the peak)."""
    gc.collect()
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    raise RuntimeError("no VmRSS in /proc/self/status")


def _evaluate(specs, out, planner=None, chunk=1):
    from socdiff_jax import evaluate as ev

    return ev.evaluate(specs, planner or _jobs.KeyedFakePlanner(), jax.random.PRNGKey(0), out, chunk=chunk,
                       progress=False)


def test_rss_is_steady_over_150_problems(tmp_path):
    _evaluate(_jobs.eval_specs(12), tmp_path / "warm")  # imports, MuJoCo, numba caches, first allocations
    before = rss_mb()
    s = _evaluate(_jobs.eval_specs(150), tmp_path / "run")
    after = rss_mb()
    print(f"RSS MiB before {before:.1f}, after 150 problems {after:.1f}")
    assert s["complete"] and s["problems_done"] == 150
    assert after - before < 25.0, (before, after)  # a 0.2 MiB/problem leak would show as 30 MiB


@pytest.mark.slow
def test_rss_is_steady_over_5400_problems(tmp_path):
    n = int(os.environ.get("SOCDIFF_MEMORY_N", "5400"))
    block = max(n // 10, 50)
    specs = _jobs.eval_specs(n)
    _evaluate(specs[:block], tmp_path / "warm")
    curve = [rss_mb()]
    for b in range(0, n, block):
        _evaluate(specs[b: b + block], tmp_path / f"run{b}")
        curve.append(rss_mb())
    print("RSS MiB per block of", block, "problems:", [round(x, 1) for x in curve])
    assert max(curve[-3:]) - curve[0] < 60.0, curve


@pytest.mark.slow  # compiles the real tiny chain once (~35 s), then plans 400 problems
def test_rss_is_steady_with_the_real_planner(tmp_path):
    from socdiff_jax import planner

    from .conftest import planner_config, tiny_model

    p = planner.Planner(cfg=planner_config(), model=tiny_model())
    specs = _jobs.eval_specs(400)
    _evaluate(specs[:40], tmp_path / "warm", planner=p, chunk=4)
    before = rss_mb()
    _evaluate(specs[40:], tmp_path / "run", planner=p, chunk=4)
    after = rss_mb()
    print(f"RSS MiB before {before:.1f}, after 360 planned problems {after:.1f}")
    assert p.trace_count == 1  # one compiled shape for the whole run
    assert after - before < 40.0, (before, after)
