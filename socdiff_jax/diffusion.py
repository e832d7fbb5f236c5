"""DDPM forward process, posterior and reverse step; joint normalisation; inpainting.

Timestep convention (used by every function here, by the model's time input and by
the planner): t is the paper's diffusion step, an integer in 1..T.
  x_0 is clean data; x_t = sqrt(abar_t) x_0 + sqrt(1 - abar_t) eps for t = 1..T,
  abar_t = prod_{s=1..t} (1 - beta_s). Sampling runs t = T, T-1, ..., 1 and
  `reverse_step(x_t, t)` returns x_{t-1}; the step at t = 1 returns x_0 and adds no noise.
Schedule arrays have length T and entry [t-1] belongs to step t (`Schedule.at`).

The reverse step is the DDPM posterior q(x_{t-1} | x_t, x0_hat) with variance
beta_t (1 - abar_{t-1}) / (1 - abar_t). EDMP's sampler adds beta_t * z instead of the
posterior standard deviation; we do not reproduce that.
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from socdiff_jax.robot import panda

SCHEDULE_KINDS = ("linear", "scaled_linear", "cosine")


@dataclasses.dataclass(frozen=True)
class DiffusionConfig:
    """Parameters from which `make_schedule` builds a Schedule (JSON-able).

    Attributes:
      T: number of diffusion steps.
      kind: "linear" (beta_start..beta_end), "scaled_linear" (the same times 1000/T,
        so abar_T ~ 0 for small T) or "cosine" (Nichol & Dhariwal, s = 0.008).
      beta_start, beta_end: linear schedule end points.
    """

    T: int = 256
    kind: str = "linear"
    beta_start: float = 1e-4
    beta_end: float = 0.02

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "DiffusionConfig":
        names = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in names})


@struct.dataclass
class Schedule:
    """Diffusion coefficients; every array is (T,) and entry [t-1] belongs to step t.

    Attributes:
      betas: beta_t.
      alphas: 1 - beta_t.
      alphas_cumprod: abar_t = prod_{s<=t} alpha_s (the paper's alpha_t in Eq. 3).
      alphas_cumprod_prev: abar_{t-1} (abar_0 = 1).
      sqrt_alphas_cumprod, sqrt_one_minus_alphas_cumprod: q_sample coefficients.
      sqrt_recip_alphas_cumprod, sqrt_recipm1_alphas_cumprod: 1/sqrt(abar), sqrt(1/abar - 1).
      posterior_variance: beta_t (1 - abar_{t-1}) / (1 - abar_t) (0 at t = 1).
      posterior_log_variance_clipped: log of it, with the t = 1 entry replaced by t = 2's
        (the t = 1 variance is 0 and its log -inf; it is never used since t = 1 adds no noise).
      posterior_mean_coef1: coefficient of x0_hat in the posterior mean.
      posterior_mean_coef2: coefficient of x_t in the posterior mean.
      T: static, number of steps.
    """

    betas: jax.Array
    alphas: jax.Array
    alphas_cumprod: jax.Array
    alphas_cumprod_prev: jax.Array
    sqrt_alphas_cumprod: jax.Array
    sqrt_one_minus_alphas_cumprod: jax.Array
    sqrt_recip_alphas_cumprod: jax.Array
    sqrt_recipm1_alphas_cumprod: jax.Array
    posterior_variance: jax.Array
    posterior_log_variance_clipped: jax.Array
    posterior_mean_coef1: jax.Array
    posterior_mean_coef2: jax.Array
    T: int = struct.field(pytree_node=False)

    def at(self, name: str, t: jax.Array) -> jax.Array:
        """Coefficient `name` at step(s) t in 1..T (any shape of t)."""
        return getattr(self, name)[jnp.asarray(t) - 1]


def make_betas(T: int, kind: str = "linear", beta_start: float = 1e-4, beta_end: float = 0.02) -> np.ndarray:
    """(T,) float64 betas for the named schedule."""
    if kind == "linear":
        return np.linspace(beta_start, beta_end, T, dtype=np.float64)
    if kind == "scaled_linear":
        scale = 1000.0 / T
        return np.linspace(beta_start * scale, min(beta_end * scale, 0.999), T, dtype=np.float64)
    if kind == "cosine":
        s = 0.008
        u = np.arange(T + 1, dtype=np.float64) / T
        f = np.cos((u + s) / (1 + s) * np.pi / 2) ** 2
        abar = f / f[0]
        return np.clip(1.0 - abar[1:] / abar[:-1], 0.0, 0.999)
    raise ValueError(f"schedule kind must be one of {SCHEDULE_KINDS}, got {kind!r}")


def make_schedule(T: int = 256, kind: str = "linear", beta_start: float = 1e-4, beta_end: float = 0.02,
                  dtype=jnp.float32) -> Schedule:
    """DDPM coefficients (computed in float64, stored in dtype)."""
    return _schedule_from_betas(make_betas(T, kind, beta_start, beta_end), dtype)


def _schedule_from_betas(betas: np.ndarray, dtype=jnp.float32) -> Schedule:
    """The Schedule of (T,) float64 betas."""
    T = betas.shape[0]
    alphas = 1.0 - betas
    abar = np.cumprod(alphas)
    abar_prev = np.concatenate([[1.0], abar[:-1]])
    post_var = betas * (1.0 - abar_prev) / (1.0 - abar)
    log_var = np.log(np.concatenate([post_var[1:2], post_var[1:]])) if T > 1 else np.zeros(1)
    arrays = dict(
        betas=betas,
        alphas=alphas,
        alphas_cumprod=abar,
        alphas_cumprod_prev=abar_prev,
        sqrt_alphas_cumprod=np.sqrt(abar),
        sqrt_one_minus_alphas_cumprod=np.sqrt(1.0 - abar),
        sqrt_recip_alphas_cumprod=np.sqrt(1.0 / abar),
        sqrt_recipm1_alphas_cumprod=np.sqrt(1.0 / abar - 1.0),
        posterior_variance=post_var,
        posterior_log_variance_clipped=log_var,
        posterior_mean_coef1=betas * np.sqrt(abar_prev) / (1.0 - abar),
        posterior_mean_coef2=(1.0 - abar_prev) * np.sqrt(alphas) / (1.0 - abar),
    )
    return Schedule(**{k: jnp.asarray(v, dtype) for k, v in arrays.items()}, T=int(T))


def schedule_from_config(cfg: DiffusionConfig) -> Schedule:
    """make_schedule(**cfg)."""
    return make_schedule(cfg.T, cfg.kind, cfg.beta_start, cfg.beta_end)


def respace(cfg: DiffusionConfig, steps: int, dtype=jnp.float32) -> tuple[Schedule, np.ndarray]:
    """A chain of `steps` denoising steps over a model trained with cfg's T (DDPM respacing, Nichol & Dhariwal
    2021, section 4): model timesteps tau_1 < ... < tau_S evenly spread over 1..T (tau_1 = 1, tau_S = T) and
    betas that keep the model's noise levels there, abar'_i = abar_{tau_i}, beta'_i = 1 - abar'_i / abar'_{i-1}
    (abar'_0 = 1), so the posterior between two kept steps is exact for the trained marginals.

    Returns (the S-step Schedule, whose entry [i-1] belongs to chain step i, and (S,) int32 tau: chain step i
    asks the model at timestep tau[i-1]). steps == T gives make_schedule's arrays bit for bit and tau = 1..T.
    """
    T = int(cfg.T)
    if not (isinstance(steps, (int, np.integer)) and 2 <= steps <= T):
        raise ValueError(f"sampling steps must be an int in [2, T = {T}] (the model's training steps), got {steps!r}")
    betas = make_betas(T, cfg.kind, cfg.beta_start, cfg.beta_end)
    if steps == T:
        return _schedule_from_betas(betas, dtype), np.arange(1, T + 1, dtype=np.int32)
    tau = np.round(np.linspace(1, T, steps)).astype(np.int32)  # spacing >= 1, so distinct
    abar = np.cumprod(1.0 - betas)[tau - 1]
    kept = 1.0 - abar / np.concatenate([[1.0], abar[:-1]])
    return _schedule_from_betas(kept, dtype), tau


def _coef(schedule: Schedule, name: str, t: jax.Array, x: jax.Array) -> jax.Array:
    """Coefficient at t, shaped to broadcast against x: t () or t (K,) with x (K, ...)."""
    c = schedule.at(name, t)
    return c.reshape(c.shape + (1,) * (x.ndim - c.ndim)).astype(x.dtype)


def q_sample(schedule: Schedule, x0: jax.Array, t: jax.Array, noise: jax.Array) -> jax.Array:
    """x_t = sqrt(abar_t) x0 + sqrt(1 - abar_t) noise; x0 (..., H, D), t () or leading-batch shaped."""
    return (_coef(schedule, "sqrt_alphas_cumprod", t, x0) * x0
            + _coef(schedule, "sqrt_one_minus_alphas_cumprod", t, x0) * noise)


def predict_x0(schedule: Schedule, x_t: jax.Array, t: jax.Array, eps: jax.Array) -> jax.Array:
    """Paper Eq. 3: x0_hat = (x_t - sqrt(1 - abar_t) eps) / sqrt(abar_t)."""
    return ((x_t - _coef(schedule, "sqrt_one_minus_alphas_cumprod", t, x_t) * eps)
            / _coef(schedule, "sqrt_alphas_cumprod", t, x_t))


def posterior(schedule: Schedule, x0_hat: jax.Array, x_t: jax.Array, t: jax.Array):
    """q(x_{t-1} | x_t, x0_hat) -> (mean like x_t, variance, clipped log variance) (broadcastable)."""
    mean = (_coef(schedule, "posterior_mean_coef1", t, x_t) * x0_hat
            + _coef(schedule, "posterior_mean_coef2", t, x_t) * x_t)
    var = _coef(schedule, "posterior_variance", t, x_t)
    log_var = _coef(schedule, "posterior_log_variance_clipped", t, x_t)
    return mean, var, log_var


#: Name kept from docs/dev/interfaces.md.
posterior_mean_var = posterior


def clip(x: jax.Array, clip_x0) -> jax.Array:
    """Clip x to clip_x0: None (no clip), a scalar c ([-c, c]) or a (lo, hi) pair broadcasting to x."""
    if clip_x0 is None:
        return x
    if isinstance(clip_x0, (tuple, list)):
        lo, hi = clip_x0
        return jnp.clip(x, jnp.asarray(lo, x.dtype), jnp.asarray(hi, x.dtype))
    return jnp.clip(x, -clip_x0, clip_x0)


def reverse_step(schedule: Schedule, x_t: jax.Array, t: jax.Array, eps: jax.Array, key: jax.Array,
                 *, clip_x0=None) -> jax.Array:
    """One DDPM ancestral step x_t -> x_{t-1} for t in 1..T (no noise at t = 1).

    Args:
      x_t: (H, D) (or any shape; t () or leading-batch shaped).
      eps: predicted noise, like x_t.
      key: PRNG key for the step's noise.
      clip_x0: None, a scalar bound or (lo, hi) applied to x0_hat before the posterior
        (1.0 in normalised space; joint limits in raw radians).
    Returns:
      x_{t-1}, like x_t.
    """
    x0_hat = clip(predict_x0(schedule, x_t, t, eps), clip_x0)
    mean, _, log_var = posterior(schedule, x0_hat, x_t, t)
    z = jax.random.normal(key, x_t.shape, x_t.dtype)
    # t = 1 returns the posterior mean (= x0_hat up to rounding); where() keeps t traced.
    nonzero = (jnp.asarray(t) > 1).astype(x_t.dtype)
    nonzero = nonzero.reshape(nonzero.shape + (1,) * (x_t.ndim - nonzero.ndim))
    return mean + nonzero * jnp.exp(0.5 * log_var) * z


_LO = np.asarray(panda.NORMALIZATION_LIMITS[:, 0], np.float32)
_HI = np.asarray(panda.NORMALIZATION_LIMITS[:, 1], np.float32)


def normalize(q: jax.Array) -> jax.Array:
    """Joint angles (..., 7) in radians -> [-1, 1] by panda.NORMALIZATION_LIMITS."""
    return 2.0 * (q - _LO) / (_HI - _LO) - 1.0


def unnormalize(x: jax.Array) -> jax.Array:
    """Inverse of `normalize`: (..., 7) in [-1, 1] -> radians."""
    return (x + 1.0) * 0.5 * (_HI - _LO) + _LO


def inpaint(x: jax.Array, start: jax.Array, goal: jax.Array) -> jax.Array:
    """Write start into waypoint 0 and goal into waypoint H-1 of x (..., H, D); same space as x."""
    assert x.shape[-1] == start.shape[-1] == goal.shape[-1], (x.shape, start.shape, goal.shape)
    start = jnp.broadcast_to(start, x[..., 0, :].shape).astype(x.dtype)
    goal = jnp.broadcast_to(goal, x[..., -1, :].shape).astype(x.dtype)
    return x.at[..., 0, :].set(start).at[..., -1, :].set(goal)
