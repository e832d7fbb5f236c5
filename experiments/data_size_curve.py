"""Success against training-set size (#6), at an equal training budget.

Usage: python experiments/data_size_curve.py --data A.npz [B.npz ...] [--sizes 1000,4000,16000,0]
           [--steps 2000] [--batch 256] [--dims 16,32,64] [--problems 16] [--k 32] [--out DIR]

One model per size (0 = every trajectory), trained with the same seed, steps, batch and network on
nested random subsets of the pooled expert data (subset n is the first n of one fixed permutation),
so the curve shows what more data buys at a fixed compute budget. A held-out set of trajectories
that no subset contains gives each model's epsilon-MSE on unseen data (same noise and steps for all).
Each model is then sampled WITHOUT guidance on the same problems with the same keys, as in
`experiments/normalisation.py` (whose training, sampler and scoring this reuses: `train_and_score`): share of samples inside the
joint limits, share passing the final mesh check, share of problems with such a sample. A CPU-scale
measurement: the small network and short budget say how the trend goes, not what the full recipe
reaches; the guided planner's success needs the device.
"""
from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax
import jax.numpy as jnp
import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "experiments"))

import normalisation as nz

from socdiff_jax import provenance, train


def heldout_loss(loaded, x0_rad: np.ndarray, seed: int = 11) -> float:
    """Epsilon MSE on held-out trajectories (radians), in the model's space, fixed t and noise."""
    x0 = loaded.to_model_space(jnp.asarray(x0_rad, jnp.float32))
    key_t, key_n = jax.random.split(jax.random.PRNGKey(seed))
    T = int(loaded.schedule.T)
    t = jax.random.randint(key_t, (x0.shape[0],), 1, T + 1)
    noise = jax.random.normal(key_n, x0.shape, jnp.float32)
    f = jax.jit(lambda p, x, tt, nn: train.diffusion_loss(p, loaded.model_cfg, loaded.schedule, x, tt, nn))
    return float(f(loaded.params, x0, t, noise))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", nargs="+", required=True)
    ap.add_argument("--sizes", default="1000,4000,16000,0", help="trajectories per model; 0 = all but the held-out")
    ap.add_argument("--heldout", type=int, default=2000)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--dims", default="16,32,64")
    ap.add_argument("--problems", type=int, default=16)
    ap.add_argument("--k", type=int, default=32)
    ap.add_argument("--set", default=str(ROOT / "data" / "testsets" / "v1" / "global.h5"))
    ap.add_argument("--out", default=str(ROOT / "experiments" / "results" / "data_size"))
    a = ap.parse_args(argv)

    data = nz.load(a.data)
    perm = np.random.default_rng(0).permutation(len(data))
    held, pool = data[perm[: a.heldout]], data[perm[a.heldout:]]
    sizes = [len(pool) if int(s) == 0 else int(s) for s in a.sizes.split(",")]
    if any(s <= 0 or s > len(pool) for s in sizes):
        print(f"error: --sizes must lie in 1..{len(pool)} (the pool after the held-out set)", file=sys.stderr)
        return 2
    expert_acc = float(np.mean(np.diff(data.astype(np.float64), 2, axis=1) ** 2))
    specs, starts, goals = nz.problem_endpoints(a.set, a.problems)
    dims = tuple(int(d) for d in a.dims.split(","))
    out = pathlib.Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    res_path = out / "data_size.json"
    res = dict(provenance.provenance(), data_files=[pathlib.Path(p).name for p in a.data],
               pool=len(pool), heldout=len(held), steps=a.steps, batch=a.batch, dims=dims, k=a.k,
               problems=len(specs), set=pathlib.Path(a.set).name, runs={})
    if res_path.is_file():  # resume: sizes already measured with the same settings are kept
        old = json.loads(res_path.read_text())
        same = all(old.get(k) == (list(v) if isinstance(v, tuple) else v) for k, v in
                   dict(pool=res["pool"], heldout=res["heldout"], steps=a.steps, batch=a.batch, dims=dims,
                        k=a.k, problems=len(specs)).items())
        if same:
            res["runs"] = old.get("runs", {})
    for n in sizes:
        if str(n) in res["runs"]:
            continue
        scored, loaded = nz.train_and_score(pool[:n], specs, starts, goals, expert_acc, dims=dims, steps=a.steps,
                                            batch=a.batch, k=a.k)
        run = {"trajectories": n, "epochs": a.steps * a.batch / n, **scored, "heldout_loss": heldout_loss(loaded, held)}
        res["runs"][str(n)] = run
        print(json.dumps({n: run}), flush=True)
        tmp = res_path.with_suffix(".tmp")
        tmp.write_text(json.dumps(res, indent=1, default=str))
        os.replace(tmp, res_path)  # each size saved as it finishes (an interrupted sweep resumes)
    runs = sorted(res["runs"].values(), key=lambda r: r["trajectories"])
    lines = ["| trajectories | passes over the data | train loss | held-out loss | within limits % | mesh-valid samples % "
             "| problems with a valid sample % |", "|---|---|---|---|---|---|---|"]
    for r in runs:
        lines.append(f"| {r['trajectories']:,} | {r['epochs']:.1f} | {r['final_loss']:.4f} | {r['heldout_loss']:.4f} | "
                     f"{r['within_limits_pct']:.1f} | {r['mesh_valid_pct']:.1f} | {r['problems_with_a_valid_sample_pct']:.1f} |")
    (out / "data_size.md").write_text("\n".join(lines) + "\n")
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        x = [r["trajectories"] for r in runs]
        fig, ax = plt.subplots(1, 2, figsize=(8, 3))
        ax[0].plot(x, [r["final_loss"] for r in runs], "o-", label="train")
        ax[0].plot(x, [r["heldout_loss"] for r in runs], "s-", label="held-out")
        ax[0].set_xscale("log"), ax[0].set_xlabel("training trajectories"), ax[0].set_ylabel("epsilon MSE")
        ax[0].legend(fontsize=7)
        ax[1].plot(x, [r["mesh_valid_pct"] for r in runs], "o-", label="mesh-valid samples %")
        ax[1].plot(x, [r["problems_with_a_valid_sample_pct"] for r in runs], "s-", label="problems with one %")
        ax[1].set_xscale("log"), ax[1].set_xlabel("training trajectories"), ax[1].legend(fontsize=7)
        fig.suptitle(f"unguided, {a.steps} steps x batch {a.batch}, U-Net {dims}; {res['machine']}", fontsize=8)
        fig.tight_layout()
        fig.savefig(out / "data_size.png", dpi=120)
    except ImportError:
        pass
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
