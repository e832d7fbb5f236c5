"""Determinism: the same key gives the same plan bit for bit on the same device.

tests/test_planner.py::test_plan_deterministic replans with the same Planner (same executable).
Here: two independently built Planners (two traces, two compiles) agree bit for bit; a different
key gives a different plan (so the comparison can fail); `socdiff plan` in two separate
processes writes byte-identical waypoints (slow).
"""
from __future__ import annotations

import json
import os
import subprocess
import sys

import jax
import numpy as np
import pytest

from .conftest import REPO, planner_config, simple_spec, tiny_model, write_json


def _fields(r):
    return (r.trajectory, r.costs, r.u_curve, r.u_ema_curve, np.array([r.start_step, r.index, r.num_checked]))


def test_two_separately_compiled_chains_agree_bit_for_bit():
    """sample_chain traced and compiled twice (two jit objects) with the same key: identical bits."""
    import jax.numpy as jnp

    from socdiff_jax import diffusion, guidance

    sched = diffusion.make_schedule(T=8, kind="scaled_linear")
    cfg = guidance.GuidanceConfig(K=4, w=0.5, start="dynamic", min_start_step=3)
    start, goal = jnp.zeros(7, jnp.float32), jnp.full(7, 0.4, jnp.float32)

    def make():
        eps = lambda x, t: 0.2 * x + 0.01 * jnp.cos(x + t[:, None, None])
        cost = lambda q, t: jnp.sum(jnp.maximum(q - 0.2, 0.0) ** 2)
        return jax.jit(lambda k: guidance.sample_chain(eps, cost, sched, start, goal, k, cfg, H=8))

    a, b = make()(jax.random.PRNGKey(3)), make()(jax.random.PRNGKey(3))
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    c = make()(jax.random.PRNGKey(4))
    assert not np.array_equal(np.asarray(c.trajectories), np.asarray(a.trajectories))  # the key matters


@pytest.mark.slow  # two compiles of the real tiny chain (~35 s each on 2 loaded cores)
def test_two_fresh_planners_agree_bit_for_bit():
    from socdiff_jax import planner

    spec = simple_spec()
    cfg = planner_config(w=0.5, start="dynamic", min_start_step=4)
    p1 = planner.Planner(cfg=cfg, model=tiny_model())
    p2 = planner.Planner(cfg=cfg, model=tiny_model())  # its own params arrays, its own jit
    a = p1.plan(spec, jax.random.PRNGKey(11))
    b = p2.plan(spec, jax.random.PRNGKey(11))
    assert p1.trace_count == 1 and p2.trace_count == 1
    for x, y in zip(_fields(a), _fields(b)):
        np.testing.assert_array_equal(x, y)
    assert a.success == b.success
    c = p1.plan(spec, jax.random.PRNGKey(12))
    assert not np.array_equal(np.asarray(c.costs), np.asarray(a.costs))  # the key matters


@pytest.mark.slow  # two processes, each compiling the H=50 chain (~30 s each on 2 loaded cores)
def test_socdiff_plan_in_two_processes_writes_identical_waypoints(tmp_path, problem_dict, tiny_model_dir):
    f = write_json(tmp_path / "p.json", problem_dict)
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    outs = []
    for i in range(2):
        out = tmp_path / f"plan{i}.json"
        proc = subprocess.run([sys.executable, "-m", "socdiff_jax.cli", "plan", str(f), "--out", str(out),
                               "--model", str(tiny_model_dir), "--k", "4", "--seed", "5"], env=env, cwd=str(REPO),
                              capture_output=True, text=True, timeout=500, check=False)
        assert proc.returncode in (0, 1), proc.stderr[-2000:]
        outs.append(json.loads(out.read_text()))
    a, b = outs
    assert a["waypoints"] == b["waypoints"]  # JSON floats: repr round-trips float64 exactly
    assert (a["cost"], a["index"], a["start_step"]) == (b["cost"], b["index"], b["start_step"])


def _primitives(jaxpr) -> set:
    """Names of every primitive in a closed jaxpr, sub-jaxprs (while, cond, custom_vjp) included."""
    names = set()

    def walk(j):
        for eqn in j.eqns:
            names.add(eqn.primitive.name)
            for v in eqn.params.values():
                for sub in (v if isinstance(v, (tuple, list)) else (v,)):
                    if hasattr(sub, "jaxpr") and hasattr(sub.jaxpr, "eqns"):
                        walk(sub.jaxpr)
                    elif hasattr(sub, "eqns"):
                        walk(sub)

    walk(jaxpr.jaxpr)
    return names


@pytest.mark.parametrize("mode", ["sum", "ensemble", "single:3", "xt", "edmp_costs"])
def test_guided_chain_has_no_scatter_add(mode):
    """No scatter-add anywhere in the planner's guided chain, gradients included.

    A gather with an index array transposes to a scatter-add; where indices collide (two robot
    boxes on one frame) GPUs sum with atomics in no fixed order, which made guided plans differ
    bit-wise between runs on an H200 (benchmarks/results/plan_h200_20261213.json). The chain is
    traced, not compiled, so this takes seconds on the CPU.
    """
    import dataclasses

    import jax.numpy as jnp

    from socdiff_jax import costs, planner
    from socdiff_jax.scene import io

    kw = {"on": "xt"} if mode == "xt" else ({} if mode == "edmp_costs" else {"mode": mode})
    cfg = planner_config(w=0.5, start=3, **kw)
    if mode == "edmp_costs":  # per-guide normalisation: one backward pass per guide
        cfg = dataclasses.replace(cfg, costs=costs.CostConfig.edmp())
    p = planner.Planner(cfg=cfg, model=tiny_model())
    obstacles = p.obstacles(io.to_problem(simple_spec()).scene)
    jaxpr = jax.make_jaxpr(
        lambda k: p._chain(p.model.params, jnp.zeros(7), jnp.full(7, 0.3), obstacles, k, cfg.guidance))(
        jax.random.PRNGKey(0))
    names = _primitives(jaxpr)
    assert "while" in names and any("custom_vjp" in n for n in names), sorted(names)  # the walk reached the loop body
    assert "scatter-add" not in names, sorted(n for n in names if "scatter" in n or "gather" in n)
