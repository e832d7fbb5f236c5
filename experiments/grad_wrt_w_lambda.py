"""Gradient of the final cost w.r.t. the guidance scale w and the softmax temperature lam.

Uses `guidance.sample_chain_soft` (a scan over all T steps with the sigmoid-relaxed detector)
on a toy problem: the Bayes-optimal denoiser of Gaussian trajectories around a straight
line (no trained model needed) and a smooth "box in the way" cost (a Gaussian bump in
joint space). Compares jax.grad with central finite differences on a small (w, lam) grid
and writes experiments/results/grad_wrt_w_lambda.json.

Run: JAX_PLATFORMS=cpu python experiments/grad_wrt_w_lambda.py
"""
from __future__ import annotations

import dataclasses
import json
import pathlib
import time

import jax
import jax.numpy as jnp
import numpy as np

from socdiff_jax import provenance
from socdiff_jax import diffusion, guidance


@dataclasses.dataclass(frozen=True)
class ToyConfig:
    """Toy set-up: sizes, data spread, obstacle, detector parameters."""

    T: int = 32
    K: int = 16
    H: int = 16
    D: int = 2
    data_std: float = 0.25
    obstacle: tuple = (0.5, -0.25)
    obstacle_radius: float = 0.2
    gamma: float = 0.8
    epsilon_rel: float = 0.02
    soft_tau_rel: float = 1.0
    seed: int = 0
    ws: tuple = (0.0, 0.01, 0.03)
    lams: tuple = (0.1, 0.3, 1.0)
    fd_w: float = 2e-3
    fd_lam_rel: float = 0.05


def make_problem(cfg: ToyConfig):
    """(schedule, eps_fn, cost_fn, start, goal)."""
    sched = diffusion.make_schedule(cfg.T, "scaled_linear")
    mu = jnp.asarray(np.linspace(0, 1, cfg.H)[:, None] * np.array([1.0, -0.5])[None], jnp.float32)
    s2 = cfg.data_std**2
    obst = jnp.asarray(cfg.obstacle, jnp.float32)

    def eps_fn(x, t):
        ab = sched.alphas_cumprod[t - 1][:, None, None]
        return jnp.sqrt(1 - ab) * (x - jnp.sqrt(ab) * mu) / (ab * s2 + 1 - ab)

    def cost_fn(q, t):
        return jnp.sum(jnp.exp(-jnp.sum((q - obst) ** 2, -1) / (2 * cfg.obstacle_radius**2)))

    return sched, eps_fn, cost_fn, mu[0], mu[-1]


def main(cfg: ToyConfig = ToyConfig()) -> dict:
    sched, eps_fn, cost_fn, start, goal = make_problem(cfg)
    key = jax.random.PRNGKey(cfg.seed)

    def run(w, lam):
        g = guidance.GuidanceConfig(K=cfg.K, w=w, lam=lam, gamma=cfg.gamma, epsilon_rel=cfg.epsilon_rel, epsilon_scale="K",
                                    start="dynamic", soft_tau_rel=cfg.soft_tau_rel)
        return guidance.sample_chain_soft(eps_fn, cost_fn, sched, start, goal, key, g, H=cfg.H)

    def losses(w, lam):
        r = run(w, lam)
        # mean J, and a soft minimum (the selection picks the lowest J)
        return jnp.mean(r.cost), -0.1 * jax.nn.logsumexp(-r.cost / 0.1), r.start_step

    mean_loss = jax.jit(lambda w, lam: losses(w, lam)[0])
    grad_mean = jax.jit(jax.grad(lambda w, lam: losses(w, lam)[0], argnums=(0, 1)))
    grad_min = jax.jit(jax.grad(lambda w, lam: losses(w, lam)[1], argnums=(0, 1)))
    info = jax.jit(losses)

    t0 = time.perf_counter()
    jax.block_until_ready(grad_mean(0.01, 1.0))
    compile_s = time.perf_counter() - t0
    rows = []
    for w in cfg.ws:
        for lam in cfg.lams:
            t1 = time.perf_counter()
            gw, gl = jax.block_until_ready(grad_mean(w, lam))
            grad_s = time.perf_counter() - t1
            gmw, gml = grad_min(w, lam)
            J, Jmin, s = info(w, lam)
            hw, hl = cfg.fd_w, cfg.fd_lam_rel * lam
            fdw = (mean_loss(w + hw, lam) - mean_loss(max(w - hw, 0.0), lam)) / (w + hw - max(w - hw, 0.0))
            fdl = (mean_loss(w, lam + hl) - mean_loss(w, lam - hl)) / (2 * hl)
            rows.append(dict(w=w, lam=lam, mean_cost=float(J), softmin_cost=float(Jmin),
                             expected_start_step=float(s), dmean_dw=float(gw), dmean_dlam=float(gl),
                             fd_dmean_dw=float(fdw), fd_dmean_dlam=float(fdl),
                             dsoftmin_dw=float(gmw), dsoftmin_dlam=float(gml), grad_seconds=grad_s))
            print(f"w={w:<5} lam={lam:<4} J={float(J):.4f} start~{float(s):5.1f} "
                  f"dJ/dw={float(gw):+.4f} (fd {float(fdw):+.4f}) dJ/dlam={float(gl):+.5f} (fd {float(fdl):+.5f})")
    out = dict(
        **provenance.provenance(),
        config=dataclasses.asdict(cfg),
        relaxation="p_t = sigmoid((epsilon - |dU~_t|) / (soft_tau_rel * epsilon)), m_t = 1 - prod_{t'>=t} (1 - p_t')",
        compile_seconds=compile_s,
        rows=rows,
    )
    path = pathlib.Path(__file__).parent / "results" / "grad_wrt_w_lambda.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {path}")
    return out


if __name__ == "__main__":
    main()
