"""DDPM schedule, q_sample / predict_x0, posterior and reverse step against numpy references."""
import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from socdiff_jax import diffusion
from socdiff_jax.robot import panda

KINDS = ["linear", "scaled_linear", "cosine"]


@pytest.mark.parametrize("kind", KINDS)
def test_alphas_cumprod_decreasing_in_unit_interval(kind):
    s = diffusion.make_schedule(64, kind)
    abar = np.asarray(s.alphas_cumprod, np.float64)
    assert abar.shape == (64,) and s.T == 64
    assert np.all(np.diff(abar) < 0) and abar[0] < 1 and abar[-1] > 0
    betas = np.asarray(s.betas, np.float64)
    assert np.all(betas > 0) and np.all(betas < 1)


def test_linear_schedule_values():
    s = diffusion.make_schedule(256, "linear", 1e-4, 0.02)
    np.testing.assert_allclose(s.betas[0], 1e-4, rtol=1e-6)
    np.testing.assert_allclose(s.betas[-1], 0.02, rtol=1e-6)
    # abar by an explicit product loop.
    prod, ref = 1.0, []
    for b in np.linspace(1e-4, 0.02, 256):
        prod *= 1.0 - b
        ref.append(prod)
    np.testing.assert_allclose(s.alphas_cumprod, ref, rtol=1e-5)


@pytest.mark.parametrize("kind", KINDS)
def test_posterior_matches_gaussian_conditioning(kind):
    """q(x_{t-1} | x_t, x0) from Bayes' rule (precision form), independent of the closed form."""
    T = 40
    s = diffusion.make_schedule(T, kind)
    betas = np.asarray(diffusion.make_betas(T, kind), np.float64)
    abar = np.cumprod(1.0 - betas)
    rng = np.random.default_rng(0)
    x0, xt = rng.normal(size=(2, 7))
    for t in range(2, T + 1):
        a_t, b_t, abar_prev = 1.0 - betas[t - 1], betas[t - 1], abar[t - 2]
        # prior x_{t-1} ~ N(sqrt(abar_prev) x0, 1 - abar_prev); likelihood x_t ~ N(sqrt(a_t) x_{t-1}, b_t)
        prec = a_t / b_t + 1.0 / (1.0 - abar_prev)
        var = 1.0 / prec
        mean = var * (np.sqrt(a_t) / b_t * xt + np.sqrt(abar_prev) / (1.0 - abar_prev) * x0)
        m, v, lv = diffusion.posterior(s, jnp.asarray(x0, jnp.float32), jnp.asarray(xt, jnp.float32), t)
        np.testing.assert_allclose(m, mean, rtol=2e-4, atol=2e-5)
        np.testing.assert_allclose(v, var, rtol=2e-4)
        np.testing.assert_allclose(lv, np.log(var), rtol=2e-4, atol=2e-5)
    # t = 1: x_0 is x0 itself (zero variance); the clipped log variance borrows t = 2's.
    m, v, lv = diffusion.posterior(s, jnp.asarray(x0, jnp.float32), jnp.asarray(xt, jnp.float32), 1)
    np.testing.assert_allclose(m, x0, rtol=1e-5, atol=1e-5)
    assert float(v.squeeze()) == 0.0 and np.isfinite(lv).all()


def test_q_sample_marginal_matches_stepwise_forward_chain():
    """Running q(x_t | x_{t-1}) step by step (Monte Carlo) reproduces q_sample's marginal."""
    T, n = 24, 20000
    s = diffusion.make_schedule(T, "linear", 1e-3, 0.2)
    betas = np.asarray(diffusion.make_betas(T, "linear", 1e-3, 0.2))
    rng = np.random.default_rng(1)
    x0 = 0.7
    x = np.full(n, x0)
    for t in range(1, T + 1):
        x = np.sqrt(1 - betas[t - 1]) * x + np.sqrt(betas[t - 1]) * rng.normal(size=n)
        if t in (1, 8, 24):
            mean_q = float(diffusion.q_sample(s, jnp.float32(x0), t, jnp.float32(0.0)))
            std_q = float(s.at("sqrt_one_minus_alphas_cumprod", t))
            assert abs(x.mean() - mean_q) < 4 * std_q / np.sqrt(n) + 1e-6
            assert abs(x.std() - std_q) < 0.02 * std_q


@pytest.mark.parametrize("kind", KINDS)
def test_predict_x0_inverts_q_sample(kind):
    s = diffusion.make_schedule(256, kind)
    rng = np.random.default_rng(0)
    x0 = jnp.asarray(rng.uniform(-1, 1, (256, 8, 7)), jnp.float32)
    noise = jnp.asarray(rng.normal(size=x0.shape), jnp.float32)
    t = jnp.arange(1, 257)
    x_t = diffusion.q_sample(s, x0, t, noise)
    rec = diffusion.predict_x0(s, x_t, t, noise)
    # float32: error grows like eps32 * |x_t| / sqrt(abar_t).
    tol = 4e-7 * (1.0 + 4.0 / np.asarray(s.sqrt_alphas_cumprod))[:, None, None]
    assert np.all(np.abs(np.asarray(rec - x0)) <= tol * 8)


def test_reverse_step_noise_and_final_step():
    s = diffusion.make_schedule(32, "linear")
    x_t = jnp.linspace(-1, 1, 8 * 7).reshape(8, 7)
    eps = jnp.full((8, 7), 0.3)
    k1, k2 = jax.random.split(jax.random.PRNGKey(0))
    # t = 1: deterministic, equals the clean prediction.
    a = diffusion.reverse_step(s, x_t, 1, eps, k1)
    b = diffusion.reverse_step(s, x_t, 1, eps, k2)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_allclose(a, diffusion.predict_x0(s, x_t, 1, eps), rtol=1e-5, atol=1e-5)
    # t = 10: Monte Carlo mean and variance equal the posterior's.
    t = 10
    keys = jax.random.split(jax.random.PRNGKey(3), 4000)
    samples = jax.jit(jax.vmap(lambda k: diffusion.reverse_step(s, x_t, t, eps, k)))(keys)
    mean, var, _ = diffusion.posterior(s, diffusion.predict_x0(s, x_t, t, eps), x_t, t)
    var = float(var.squeeze())
    np.testing.assert_allclose(samples.mean(0), mean, atol=5 * np.sqrt(var / 4000))
    np.testing.assert_allclose(samples.var(0).mean(), var, rtol=0.05)
    # Batched x with per-sample t under jit: t = 1 rows carry no noise.
    xb = jnp.stack([x_t, x_t])
    out = jax.jit(diffusion.reverse_step)(s, xb, jnp.array([1, 10]), jnp.stack([eps, eps]), k1)
    np.testing.assert_allclose(out[0], a, rtol=1e-6, atol=1e-6)
    # Clipping x0_hat to [-1, 1].
    big = diffusion.reverse_step(s, 5 * x_t, 1, 0 * eps, k1, clip_x0=1.0)
    assert float(jnp.abs(big).max()) <= 1.0 + 1e-6


def test_normalize_round_trip_and_limits():
    lo, hi = panda.NORMALIZATION_LIMITS[:, 0], panda.NORMALIZATION_LIMITS[:, 1]
    np.testing.assert_allclose(diffusion.normalize(jnp.asarray(lo, jnp.float32)), -1, atol=1e-6)
    np.testing.assert_allclose(diffusion.normalize(jnp.asarray(hi, jnp.float32)), 1, atol=1e-6)
    q = np.random.default_rng(0).uniform(lo, hi, (5, 7)).astype(np.float32)
    np.testing.assert_allclose(diffusion.unnormalize(diffusion.normalize(q)), q, atol=1e-5)


def test_inpaint_endpoints_only():
    x = jnp.zeros((2, 6, 7))
    start, goal = jnp.arange(7.0), -jnp.arange(7.0)
    y = diffusion.inpaint(x, start, goal)
    np.testing.assert_array_equal(y[:, 0], np.broadcast_to(start, (2, 7)))
    np.testing.assert_array_equal(y[:, -1], np.broadcast_to(goal, (2, 7)))
    np.testing.assert_array_equal(y[:, 1:-1], 0)
    y1 = diffusion.inpaint(x[0], start, goal)
    np.testing.assert_array_equal(y1, y[0])


@pytest.mark.parametrize("kind", diffusion.SCHEDULE_KINDS)
def test_respaced_schedule_keeps_the_trained_noise_levels(kind):
    """diffusion.respace against the DDPM algebra written out here in float64: the kept steps are evenly spread
    over 1..T with both ends, abar' is the full schedule's abar there, and the posterior between two kept steps
    is the Gaussian conditioning of q(x_{tau_{i-1}} | x0) on x_{tau_i}."""
    cfg = diffusion.DiffusionConfig(T=256, kind=kind)
    betas = diffusion.make_betas(cfg.T, kind)
    abar_full = np.cumprod(1.0 - betas)
    for S in (2, 17, 64, 255):
        sched, tau = diffusion.respace(cfg, S)
        assert sched.T == S and tau.shape == (S,) and tau.dtype == np.int32
        assert tau[0] == 1 and tau[-1] == cfg.T and np.all(np.diff(tau) >= 1)
        np.testing.assert_allclose(np.diff(tau), (cfg.T - 1) / (S - 1), atol=1.0)
        a = abar_full[tau - 1]
        a_prev = np.concatenate([[1.0], a[:-1]])
        np.testing.assert_allclose(np.asarray(sched.alphas_cumprod), a, rtol=1e-6)
        var = (1.0 - a_prev) / (1.0 - a) * (1.0 - a / a_prev)
        np.testing.assert_allclose(np.asarray(sched.posterior_variance), var, rtol=1e-5, atol=1e-12)
        c1 = np.sqrt(a_prev) * (1.0 - a / a_prev) / (1.0 - a)
        c2 = np.sqrt(a / a_prev) * (1.0 - a_prev) / (1.0 - a)
        np.testing.assert_allclose(np.asarray(sched.posterior_mean_coef1), c1, rtol=1e-5)
        np.testing.assert_allclose(np.asarray(sched.posterior_mean_coef2), c2, rtol=1e-5)
        assert float(sched.posterior_variance[0]) == 0.0  # the last chain step (model t = 1) adds no noise


def test_respace_to_T_is_the_schedule_and_bad_steps_are_refused():
    cfg = diffusion.DiffusionConfig(T=64)
    sched, tau = diffusion.respace(cfg, 64)
    full = diffusion.schedule_from_config(cfg)
    for name in ("betas", "alphas_cumprod", "posterior_variance", "posterior_mean_coef1", "posterior_mean_coef2"):
        np.testing.assert_array_equal(np.asarray(getattr(sched, name)), np.asarray(getattr(full, name)))
    np.testing.assert_array_equal(tau, np.arange(1, 65))
    for bad in (0, 1, 65, 8.0, True):
        with pytest.raises(ValueError, match=r"\[2, T = 64\]"):
            diffusion.respace(cfg, bad)
