"""Joint space for the diffusion model: normalised [-1, 1] against raw radians, at an equal budget.

Usage: python experiments/normalisation.py --data A.npz [B.npz ...] [--steps 600] [--batch 256]
           [--dims 16,32,64] [--problems 16] [--k 64] [--out experiments/results/normalisation]

Two models that differ only in `TrainConfig.normalise` are trained on the same trajectories with the
same seed, steps and batch (Adam 1e-3, float32), then sampled WITHOUT guidance (plain DDPM, start and
goal inpainted, T = 256) on the same problems: n problems spread over the v1 global set, their goal
configuration taken from the set, K samples each, the same keys. What is measured per model:
  - the final training loss (epsilon MSE; both predict unit-variance noise, so it is comparable);
  - the share of samples inside the joint limits at every waypoint;
  - the share of samples that pass the final MuJoCo mesh check (environment, self, limits, with
    interpolation) and the share of problems with at least one such sample (unguided success);
  - smoothness: the mean squared second difference of the joint path, over the expert data's.
Guidance is left out on purpose: it would add the costs' effect to the model's, and on a CPU it is
the slow part. A small network and a short budget keep this a CPU experiment; the result says which
space learns faster at small scale, not what the full recipe reaches.
"""
from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys
import tempfile
import time

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from socdiff_jax import diffusion, evaluate as ev, model as model_lib, provenance, train  # noqa: E402
from socdiff_jax.robot import panda  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[1]


def load(paths) -> np.ndarray:
    parts = []
    for p in paths:
        with np.load(p) as z:
            for k in ("global_solutions", "hybrid_solutions"):
                if k in z.files and len(z[k]):
                    parts.append(np.asarray(z[k], np.float32))
    data = np.concatenate(parts)
    assert data.ndim == 3 and data.shape[1:] == (50, 7) and np.isfinite(data).all(), data.shape
    return data


def sampler(loaded, K: int):
    """jitted (start (P,7), goal (P,7), key) -> (P, K, H, 7) radians: unguided DDPM, endpoints inpainted."""
    sched, mcfg, params = loaded.schedule, loaded.model_cfg, loaded.params
    T = int(sched.T)

    def one(start, goal, key):
        s, g = loaded.to_model_space(start), loaded.to_model_space(goal)
        x = jax.random.normal(key, (K, 50, 7), jnp.float32)
        x = diffusion.inpaint(x, s, g)

        def body(x, t):
            eps = model_lib.apply(params, mcfg, x, jnp.full((K,), t, jnp.int32))
            x = diffusion.reverse_step(sched, x, t, eps, jax.random.fold_in(key, t))
            return diffusion.inpaint(x, s, g), None

        x, _ = jax.lax.scan(body, x, jnp.arange(T, 0, -1))
        return loaded.from_model_space(x)

    return jax.jit(jax.vmap(one))


def score(specs, samples: np.ndarray, expert_acc: float) -> dict:
    from socdiff_jax.check import MeshChecker, within_limits
    from socdiff_jax.scene import io

    P, K = samples.shape[:2]
    in_lim = valid = 0
    solved = 0
    acc = []
    for p, spec in enumerate(specs):
        checker = MeshChecker(io.to_problem(spec).scene)
        any_ok = False
        for k in range(K):
            w = samples[p, k].astype(np.float64)
            acc.append(float(np.mean(np.diff(w, 2, axis=0) ** 2)))
            if not np.all(within_limits(w)):
                continue
            in_lim += 1
            if checker.check_trajectory(w).valid:
                valid += 1
                any_ok = True
        solved += any_ok
    return {"samples": P * K, "within_limits_pct": 100.0 * in_lim / (P * K),
            "mesh_valid_pct": 100.0 * valid / (P * K), "problems_with_a_valid_sample_pct": 100.0 * solved / P,
            "mean_sq_second_difference_over_expert": float(np.mean(acc)) / expert_acc}


def problem_endpoints(set_path, n: int):
    """n problems spread over a test set with their stored goal configurations: specs, starts (n, 7), goals (n, 7)."""
    specs = ev.load_problems(set_path, n, use_goal_q=True, select="spread")
    starts = jnp.asarray(np.stack([s.start for s in specs]), jnp.float32)
    goals = jnp.asarray(np.stack([s.goal_q for s in specs]), jnp.float32)
    return specs, starts, goals


def train_and_score(data: np.ndarray, specs, starts, goals, expert_acc: float, *, dims: tuple, steps: int,
                    batch: int, k: int, normalise: bool = True):
    """Train one small model (Adam 1e-3, seed 0) on data, sample it unguided on the problems with fixed
    keys and score the samples -> (run dict: final_loss, train_wall_s, sample_wall_s, score(); the model)."""
    from socdiff_jax import checkpoint

    cfg = train.TrainConfig(model=model_lib.UNetConfig(dims=dims), optimizer="adam", lr=1e-3, batch=batch,
                            steps=steps, normalise=normalise, seed=0, log_every=10, ckpt_every=10 * max(1, steps // 10))
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        s = train.train(cfg, data, d, progress=False)
        wall = time.perf_counter() - t0
        loaded = checkpoint.load_model(pathlib.Path(d) / checkpoint.EXPORT_DIR)
    t0 = time.perf_counter()
    samples = np.asarray(sampler(loaded, k)(starts, goals, jax.random.split(jax.random.PRNGKey(7), len(specs))))
    t_sample = time.perf_counter() - t0
    run = {"final_loss": s.final_loss, "train_wall_s": wall, "sample_wall_s": t_sample,
           **score(specs, samples, expert_acc)}
    return run, loaded


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", nargs="+", required=True)
    ap.add_argument("--steps", type=int, default=600)
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--dims", default="16,32,64")
    ap.add_argument("--problems", type=int, default=16)
    ap.add_argument("--k", type=int, default=64)
    ap.add_argument("--set", default=str(ROOT / "data" / "testsets" / "v1" / "global.h5"))
    ap.add_argument("--out", default=str(ROOT / "experiments" / "results" / "normalisation"))
    a = ap.parse_args(argv)
    data = load(a.data)
    expert_acc = float(np.mean(np.diff(data.astype(np.float64), 2, axis=1) ** 2))
    specs, starts, goals = problem_endpoints(a.set, a.problems)
    dims = tuple(int(d) for d in a.dims.split(","))
    res = dict(provenance.provenance(), data_files=[pathlib.Path(p).name for p in a.data],
               trajectories=int(len(data)), steps=a.steps, batch=a.batch, dims=dims, k=a.k,
               problems=len(specs), set=pathlib.Path(a.set).name, runs={})
    for name, normalise in (("normalised", True), ("raw", False)):
        run, _ = train_and_score(data, specs, starts, goals, expert_acc, dims=dims, steps=a.steps, batch=a.batch,
                                 k=a.k, normalise=normalise)
        res["runs"][name] = run
        print(json.dumps({name: run}), flush=True)
    out = pathlib.Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "normalisation.json").write_text(json.dumps(res, indent=1, default=str))
    lines = ["| joint space | final loss | within limits % | mesh-valid samples % | problems with a valid sample % "
             "| mean sq. 2nd difference / expert's |", "|---|---|---|---|---|---|"]
    for name, r in res["runs"].items():
        lines.append(f"| {name} | {r['final_loss']:.4f} | {r['within_limits_pct']:.1f} | {r['mesh_valid_pct']:.1f} | "
                     f"{r['problems_with_a_valid_sample_pct']:.1f} | {r['mean_sq_second_difference_over_expert']:.2f} |")
    (out / "normalisation.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
