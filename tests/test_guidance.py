"""Guided chain (Algorithm 1): detector, fixed starts, determinism, guidance effect, ensemble.

References are independent of the code under test: numpy recursions of the linear-Gaussian
DDPM chain, numpy softmax/EMA for the detector, Monte Carlo moments, finite differences.
"""
import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from socdiff_jax import diffusion
from socdiff_jax import guidance as G

T, K, H, D = 16, 8, 8, 2


SCHED = diffusion.make_schedule(T, "linear", beta_start=1e-3, beta_end=0.35)  # abar_T ~ 0 at T = 16
MU = jnp.asarray(np.linspace(0.0, 1.0, H)[:, None] * np.array([1.0, -0.5])[None], jnp.float32)  # (H, D)
S2 = 0.05**2


def gaussian_eps(x, t):
    """Exact eps of data x0 ~ N(MU, S2 I): E[eps | x_t] (the Bayes-optimal denoiser)."""
    ab = SCHED.alphas_cumprod[t - 1][:, None, None]
    return jnp.sqrt(1 - ab) * (x - jnp.sqrt(ab) * MU) / (ab * S2 + 1 - ab)


def _np_coeffs():
    b = np.linspace(1e-3, 0.35, T)  # the betas of SCHED, rebuilt in float64
    ab = np.cumprod(1 - b)
    abp = np.concatenate([[1.0], ab[:-1]])
    c1 = b * np.sqrt(abp) / (1 - ab)
    c2 = (1 - abp) * np.sqrt(1 - b) / (1 - ab)
    var = b * (1 - abp) / (1 - ab)
    return b, ab, c1, c2, var


def _np_linear_chain():
    """Per-step affine map x_{t-1} = a_t x_t + b_t + sig_t z of the Gaussian-eps chain, t=T..1."""
    b, ab, c1, c2, var = _np_coeffs()
    out = []
    for t in range(T, 0, -1):
        i = t - 1
        k = np.sqrt(1 - ab[i]) / (ab[i] * S2 + 1 - ab[i])
        a = c1[i] * (1 - np.sqrt(1 - ab[i]) * k) / np.sqrt(ab[i]) + c2[i]
        bb = c1[i] * np.sqrt(1 - ab[i]) * k  # times MU
        sig = np.sqrt(var[i]) if t > 1 else 0.0
        out.append((t, a, bb, sig, c1[i] / np.sqrt(ab[i]) + c2[i]))
    return out


# ----------------------------------------------------------------------------- the chain itself


def test_unguided_chain_moments_match_linear_gaussian_reference():
    """start='off': Monte Carlo moments of the interior equal the numpy recursion's."""
    Kmc = 256
    cfg = G.GuidanceConfig(K=Kmc, start="off")
    zero_cost = lambda q, t: jnp.sum(q) * 0.0
    r = jax.jit(lambda k: G.sample_chain(gaussian_eps, zero_cost, SCHED, MU[0], MU[-1], k, cfg, H=H))(
        jax.random.PRNGKey(3))
    m, v = np.zeros((H, D)), np.ones((H, D))
    for t, a, bb, sig, _ in _np_linear_chain():
        m, v = a * m + bb * np.asarray(MU), a * a * v + sig * sig
    x = np.asarray(r.trajectories)[:, 1:-1]
    assert np.all(np.isfinite(x))
    se = np.sqrt(v[1:-1]) / np.sqrt(Kmc)
    assert np.all(np.abs(x.mean(0) - m[1:-1]) < 5 * se), (x.mean(0), m[1:-1])
    pooled = (x - x.mean(0)).var(0).mean()
    assert abs(pooled / v[1:-1].mean() - 1) < 0.1, (pooled, v[1:-1].mean())
    np.testing.assert_allclose(np.asarray(r.trajectories)[:, 0], np.broadcast_to(MU[0], (Kmc, D)))
    np.testing.assert_allclose(np.asarray(r.trajectories)[:, -1], np.broadcast_to(MU[-1], (Kmc, D)))
    assert int(r.start_step) == 0 and float(r.guide_mask.sum()) == 0.0


# ----------------------------------------------------------------------------- fixed starts

C_LIN = np.array([0.7, -0.3], np.float32)


def _lin_cost(q, t):
    return jnp.sum(q * C_LIN)


@pytest.fixture(scope="module")
def lin_runs():
    key = jax.random.PRNGKey(11)

    def run(start):
        cfg = G.GuidanceConfig(K=K, w=0.2, start=start)
        return G.sample_chain(gaussian_eps, _lin_cost, SCHED, MU[0], MU[-1], key, cfg, H=H)

    return {start: jax.jit(run, static_argnums=0)(start) for start in ("off", 5)}


def _np_guidance_offset(s, w=0.2):
    """Exact difference chain(start=s) - chain(off) for a linear cost (noise cancels)."""
    d = np.zeros((H, D))
    c = np.broadcast_to(C_LIN, (H, D)).copy()
    c[0] = c[-1] = 0.0
    for t, a, _, _, gcoef in _np_linear_chain():
        m = 1.0 if t <= s else 0.0
        # eps is reused (computed before the update), so the update enters via x0 and x_t
        d = a * d - w * m * gcoef * c
    return d


def test_fixed_start_boundary_exact(lin_runs):
    d = np.asarray(lin_runs[5].trajectories - lin_runs["off"].trajectories)
    ref = _np_guidance_offset(5)
    np.testing.assert_allclose(d, np.broadcast_to(ref, d.shape), atol=2e-5)
    # one step more or less of guidance is distinguishable
    for s_wrong in (4, 6):
        assert np.abs(d - _np_guidance_offset(s_wrong)).max() > 1e-3
    assert int(lin_runs[5].start_step) == 5
    np.testing.assert_array_equal(np.asarray(lin_runs[5].guide_mask), (np.arange(1, T + 1) <= 5).astype(np.float32))


def test_u_curve_recorded_on_every_step(lin_runs):
    # U is in [1, K] on every step, detector phase and guided phase alike
    u = np.asarray(lin_runs[5].u_curve)
    assert np.all(u >= 1 - 1e-5) and np.all(u <= K + 1e-4)


# ----------------------------------------------------------------------------- detector

Z = np.linspace(0.0, 1.0, K).astype(np.float32)  # per-sample feature, J_k = s_t * z_k


def _pinned_eps(x, t):
    """eps that makes x0_hat == X0 at every step: x0_hat depends only on the sample index."""
    X0 = jnp.zeros((K, H, D)).at[:, 1, 0].set(Z)
    ab = SCHED.alphas_cumprod[t - 1][:, None, None]
    return (x - jnp.sqrt(ab) * X0) / jnp.sqrt(1 - ab)


def _scaled_cost(scale):
    return lambda q, t: scale[t] * q[1, 0]


def _np_u(J, lam):
    w = np.exp(-(J - J.min()) / lam)
    w = w / w.sum()
    return 1.0 / np.sum(w * w)


def _np_detector(scale, lam, gamma, eps, guard=True, relative=False):
    """Python reference: fire step (0 if never), U curve (index t-1); relative: eps x U~_t."""
    ema_prev, fire, us = 0.0, 0, np.zeros(T)
    for t in range(T, 0, -1):
        u = _np_u(scale[t] * Z.astype(np.float64), lam)
        us[t - 1] = u
        ema = gamma * ema_prev + (1 - gamma) * u
        if abs(ema - ema_prev) < eps * (ema if relative else 1.0) and (t < T or not guard) and fire == 0:
            fire = t
        ema_prev = ema
    return fire, us


@pytest.fixture(scope="module")
def detector_fn():
    def run(scale, gamma, eps_rel, key):
        cfg = G.GuidanceConfig(K=K, w=0.0, lam=0.1, gamma=gamma, epsilon_rel=eps_rel, epsilon_scale="K", start="dynamic")
        return G.sample_chain(_pinned_eps, _scaled_cost(scale), SCHED, jnp.zeros(D), jnp.zeros(D), key, cfg, H=H)

    return jax.jit(run)


def _plateau_scale():
    # U rises from ~1 (one sample dominates) to a plateau as the cost spread shrinks
    t = np.arange(T + 1, dtype=np.float64)
    return np.where(t >= 10, 0.1 * 2.0 ** ((t - 9) * 0.9), 0.1).astype(np.float32)


def test_detector_fires_at_plateau(detector_fn):
    scale = _plateau_scale()
    gamma, eps_rel = 0.5, 0.01
    r = detector_fn(jnp.asarray(scale), gamma, eps_rel, jax.random.PRNGKey(0))
    fire, us = _np_detector(scale, 0.1, gamma, eps_rel * K)
    assert 1 <= fire < 10, fire  # inside the plateau t <= 9
    assert int(r.start_step) == fire
    np.testing.assert_allclose(np.asarray(r.u_curve), us, rtol=1e-4)


def test_detector_never_fires_at_first_step(detector_fn):
    # U_T ~ 1 and slow EMA: (1 - gamma) U_T < epsilon, so the unguarded rule fires at t = T
    scale = _plateau_scale()
    scale[T] = 1e3
    gamma, eps_rel = 0.95, 0.01
    fire_unguarded, _ = _np_detector(scale, 0.1, gamma, eps_rel * K, guard=False)
    assert fire_unguarded == T  # the artefact exists in this set-up
    fire, _ = _np_detector(scale, 0.1, gamma, eps_rel * K, guard=True)
    r = detector_fn(jnp.asarray(scale), gamma, eps_rel, jax.random.PRNGKey(0))
    assert int(r.start_step) == fire < T


def test_detector_never_firing_reports_zero(detector_fn):
    # U oscillates between ~1 and ~K every step: the EMA never settles
    scale = np.where(np.arange(T + 1) % 2 == 0, 1e3, 1e-4).astype(np.float32)
    gamma, eps_rel = 0.5, 0.01
    assert _np_detector(scale, 0.1, gamma, eps_rel * K)[0] == 0
    r = detector_fn(jnp.asarray(scale), gamma, eps_rel, jax.random.PRNGKey(0))
    assert int(r.start_step) == 0
    assert float(jnp.sum(r.guide_mask)) == 0.0
    assert np.all(np.isfinite(np.asarray(r.trajectories)))
    assert np.all(np.asarray(r.u_curve) >= 1 - 1e-5)  # every step recorded


@pytest.mark.slow
def test_vmap_over_problems_matches_single_runs():
    """A batched while_loop with members firing at different steps equals per-problem runs."""
    scales = np.stack([_plateau_scale(), np.where(np.arange(T + 1) % 2 == 0, 1e3, 1e-4), _plateau_scale() * 0 + 1e-3])
    scales = jnp.asarray(scales, jnp.float32)
    keys = jax.random.split(jax.random.PRNGKey(5), 3)
    cfg = G.GuidanceConfig(K=K, w=0.05, lam=0.1, gamma=0.5, epsilon_rel=0.01, epsilon_scale="K", start="dynamic")

    def run(scale, key):
        return G.sample_chain(_pinned_eps, _scaled_cost(scale), SCHED, jnp.zeros(D), jnp.zeros(D), key, cfg, H=H)

    rb = jax.jit(jax.vmap(run))(scales, keys)
    starts = [int(s) for s in rb.start_step]
    assert len(set(starts)) >= 2, starts  # members really differ
    assert np.all(np.isfinite(np.asarray(rb.trajectories)))
    single = jax.jit(run)
    for p in range(3):
        rp = single(scales[p], keys[p])
        assert int(rp.start_step) == starts[p]
        np.testing.assert_allclose(np.asarray(rb.trajectories[p]), np.asarray(rp.trajectories), atol=1e-5)


# ----------------------------------------------------------------------------- guidance on a toy scene

OBST = jnp.asarray([0.5, -0.25], jnp.float32)  # on the straight line MU passes


def bump_cost(q, t):
    """A smooth 'box in the way': Gaussian bump at OBST in joint space, summed over waypoints."""
    d2 = jnp.sum((q - OBST) ** 2, -1)
    return jnp.sum(jnp.exp(-d2 / (2 * 0.2**2)))


@pytest.fixture(scope="module")
def bump_fn():
    def run(w, key):
        # w = 0 is the unguided chain (same key, same noise)
        cfg = G.GuidanceConfig(K=K, w=w, lam=0.5, gamma=0.5, epsilon_rel=0.02, start=16)
        return G.sample_chain(gaussian_eps, bump_cost, SCHED, MU[0], MU[-1], key, cfg, H=H)

    return jax.jit(run)


def test_guidance_lowers_cost(bump_fn):
    keys = jax.random.split(jax.random.PRNGKey(1), 3)
    for k in keys:
        j_off = float(bump_fn(0.0, k).cost.mean())
        j_on = float(bump_fn(0.1, k).cost.mean())
        assert j_on < 0.25 * j_off, (j_on, j_off)


def test_determinism(bump_fn):
    k = jax.random.PRNGKey(7)
    a, b = bump_fn(0.02, k), bump_fn(0.02, k)
    np.testing.assert_array_equal(np.asarray(a.trajectories), np.asarray(b.trajectories))
    c = bump_fn(0.02, jax.random.PRNGKey(8))
    assert np.abs(np.asarray(a.trajectories) - np.asarray(c.trajectories)).max() > 1e-3


@pytest.mark.parametrize("start", [16, 6, "dynamic"])
@pytest.mark.parametrize("soft", [False, True])
def test_w_split_guides_each_half_at_its_own_scale(start, soft):
    """w_split r: samples k < K / 2 are the chain at w, the others the chain at r w (same key; the samples of the
    toy chain are independent and the detector runs before any guidance, so the start is the same too)."""
    def run(w, r):
        cfg = G.GuidanceConfig(K=K, w=w, w_split=r, lam=0.5, gamma=0.5, epsilon_rel=0.02, start=start)
        chain = G.sample_chain_soft if soft else G.sample_chain
        kw = {"hard": True} if soft else {}
        return jax.jit(lambda: chain(gaussian_eps, bump_cost, SCHED, MU[0], MU[-1], jax.random.PRNGKey(3), cfg,
                                     H=H, **kw))()

    split, hi, lo = run(0.1, 0.25), run(0.1, 1.0), run(0.025, 1.0)
    assert int(split.start_step) == int(hi.start_step) == int(lo.start_step) > 0
    x, h = np.asarray(split.trajectories), K // 2
    np.testing.assert_allclose(x[:h], np.asarray(hi.trajectories)[:h], atol=1e-6)
    np.testing.assert_allclose(x[h:], np.asarray(lo.trajectories)[h:], atol=1e-6)
    assert np.abs(x[h:] - np.asarray(hi.trajectories)[h:]).max() > 1e-3  # the halves really differ


def test_w_split_scales_validation_and_variant_modifier():
    cfg = G.GuidanceConfig(K=5, w=0.1, w_split=0.5)
    np.testing.assert_allclose(np.asarray(cfg.sample_scales(5)), [0.1, 0.1, 0.05, 0.05, 0.05], rtol=1e-6)
    np.testing.assert_array_equal(np.asarray(G.GuidanceConfig(K=4, w=0.1).sample_scales(4)), np.full(4, np.float32(0.1)))
    for bad in (-0.5, float("nan"), float("inf"), True, "0.5"):
        with pytest.raises(ValueError, match="w_split"):
            G.GuidanceConfig(K=4, w_split=bad)
    v = G.variant("dynamic+rad+w:0.008333+wsplit:0.25", K=8)
    assert v == G.GuidanceConfig(K=8, w=0.008333, w_split=0.25)
    for bad, match in (("off+wsplit:0.5", "no guidance to split"), ("dynamic+wsplit:x", "wsplit:R needs a number"),
                       ("dynamic+wsplit:-1", "w_split")):
        with pytest.raises(ValueError, match=match):
            G.variant(bad, K=8)


# ----------------------------------------------------------------------------- ensemble


def test_guide_assignment_slices():
    for k_, g_ in ((500, 12), (24, 12), (7, 3)):
        a = np.asarray(G.guide_assignment(k_, g_))
        assert np.all(np.diff(a) >= 0) and a[0] == 0 and a[-1] == g_ - 1  # contiguous slices
        counts = np.bincount(a, minlength=g_)
        assert counts.max() - counts.min() <= 1 and counts.sum() == k_
        # slice i is [ceil(i K / G), ceil((i+1) K / G))
        for i in range(g_):
            np.testing.assert_array_equal(np.nonzero(a == i)[0], np.arange(-(-i * k_ // g_), -(-(i + 1) * k_ // g_)))


_GUIDE_DIRS = jnp.asarray(np.stack([np.cos(2 * np.pi * np.arange(12) / 12), np.sin(2 * np.pi * np.arange(12) / 12)], -1),
                          jnp.float32)


def _push_guide(q, t, i):
    """Guide i of the ensemble tests: linear, a constant push along direction angle 2 pi i / 12."""
    return -jnp.sum(q * _GUIDE_DIRS[i])


def test_ensemble_mode_guides_each_slice():
    """Guide i pushes along direction angle 2 pi i / 12: each slice moves along its own guide's."""
    Ke = 24
    guide = _push_guide

    def run(w, k):
        cfg = G.GuidanceConfig(K=Ke, w=w, start=16, mode="ensemble")
        return G.sample_chain(gaussian_eps, bump_cost, SCHED, MU[0], MU[-1], k, cfg, H=H, guide_cost_fn=guide)

    f = jax.jit(run)
    key = jax.random.PRNGKey(2)
    disp = np.asarray(f(0.1, key).trajectories - f(0.0, key).trajectories)[:, 1:-1].mean(1)  # (K, D)
    got = np.mod(np.round(np.arctan2(disp[:, 1], disp[:, 0]) / (2 * np.pi / 12)), 12).astype(int)
    np.testing.assert_array_equal(got, np.arange(Ke) * 12 // Ke)
    # the summed cost_fn is still what is reported at t = 0
    np.testing.assert_allclose(np.asarray(f(0.1, key).cost),
                               np.asarray(jax.vmap(lambda q: bump_cost(q, 0))(f(0.1, key).trajectories)), rtol=1e-5)


# ----------------------------------------------------------------------------- soft chain


def test_soft_chain_hard_mask_equals_hard_chain(detector_fn):
    scale = jnp.asarray(_plateau_scale())
    cfg = G.GuidanceConfig(K=K, w=0.05, lam=0.1, gamma=0.5, epsilon_rel=0.01, epsilon_scale="K", start="dynamic")
    key = jax.random.PRNGKey(4)
    rh = jax.jit(lambda: G.sample_chain(_pinned_eps, _scaled_cost(scale), SCHED, jnp.zeros(D), jnp.zeros(D), key,
                                        cfg, H=H))()
    rs = jax.jit(lambda: G.sample_chain_soft(_pinned_eps, _scaled_cost(scale), SCHED, jnp.zeros(D), jnp.zeros(D),
                                             key, cfg, H=H, hard=True))()
    assert int(rh.start_step) > 0
    assert abs(float(rs.start_step) - int(rh.start_step)) < 1e-4
    np.testing.assert_allclose(np.asarray(rs.trajectories), np.asarray(rh.trajectories), atol=1e-5)
    np.testing.assert_allclose(np.asarray(rs.guide_mask), np.asarray(rh.guide_mask))


def _wide_eps(x, t):
    """Exact eps of x0 ~ N(MU, 0.25^2 I): diverse samples, so U (and lam) matter."""
    ab = SCHED.alphas_cumprod[t - 1][:, None, None]
    return jnp.sqrt(1 - ab) * (x - jnp.sqrt(ab) * MU) / (ab * 0.0625 + 1 - ab)


@pytest.mark.slow
def test_soft_chain_gradient_matches_finite_differences():
    key = jax.random.PRNGKey(9)

    def loss(w, lam):
        cfg = G.GuidanceConfig(K=K, w=w, lam=lam, gamma=0.5, epsilon_rel=0.05, epsilon_scale="K", start="dynamic", soft_tau_rel=1.0)
        r = G.sample_chain_soft(_wide_eps, bump_cost, SCHED, MU[0], MU[-1], key, cfg, H=H)
        return jnp.mean(r.cost)

    vg = jax.jit(jax.value_and_grad(loss, argnums=(0, 1)))
    f = jax.jit(loss)
    w0, lam0 = 0.01, 0.1
    _, (gw, gl) = vg(w0, lam0)
    hw, hl = 1e-3, 5e-3
    fd_w = (f(w0 + hw, lam0) - f(w0 - hw, lam0)) / (2 * hw)
    fd_l = (f(w0, lam0 + hl) - f(w0, lam0 - hl)) / (2 * hl)
    print("grad", float(gw), float(fd_w), float(gl), float(fd_l))
    assert gw < 0  # more guidance, lower cost
    assert abs(float(fd_l)) > 1e-4  # lam really reaches the cost through the soft detector
    np.testing.assert_allclose(float(gw), float(fd_w), rtol=0.05)
    np.testing.assert_allclose(float(gl), float(fd_l), rtol=0.1)


def test_config_validation():
    with pytest.raises(ValueError):
        G.GuidanceConfig(start="sometimes")
    with pytest.raises(ValueError):
        G.GuidanceConfig(on="x1")
    assert G.GuidanceConfig(K=500, epsilon_rel=1e-3).epsilon == pytest.approx(0.5)
    with pytest.raises(ValueError):
        G.GuidanceConfig(epsilon_scale="U")
    assert G.ema_warmup_steps(0.5, 1.0, 0.01) == 1 + int(np.ceil(np.log(0.02) / np.log(0.5)))


def test_sample_steps_is_checked_and_named_by_its_variant_modifier():
    """GuidanceConfig.sample_steps: 0 or an int >= 2; "+steps:N" sets it; a chain given a schedule of another
    length refuses before tracing anything (the planner builds the respaced one, diffusion.respace)."""
    for bad in (1, -3, 2.5, True):
        with pytest.raises(ValueError, match="sample_steps"):
            G.GuidanceConfig(sample_steps=bad)
    assert G.variant("dynamic+rad+w:0.008333+steps:64").sample_steps == 64
    assert G.variant("dynamic+rad").sample_steps == 0
    with pytest.raises(ValueError, match="steps:N needs an integer"):
        G.variant("dynamic+steps:many")
    cfg = G.GuidanceConfig(K=K, sample_steps=T // 2)
    for chain in (G.sample_chain, G.sample_chain_lockstep):
        with pytest.raises(ValueError, match=f"sample_steps = {T // 2} needs a schedule of that many steps"):
            chain(_pinned_eps, _scaled_cost(jnp.ones(T + 1)), SCHED, jnp.zeros(D), jnp.zeros(D),
                  jax.random.PRNGKey(0), cfg, H=H)
    base = G.GuidanceConfig(K=K, gamma=0.9, epsilon_rel=5e-3)
    kept = base.with_sample_steps(32, 256)  # one chain step spans 8 model steps
    assert kept.sample_steps == 32 and kept.gamma == pytest.approx(0.9 ** 8) and kept.epsilon_rel == pytest.approx(0.04)
    assert base.with_sample_steps(256, 256) == base
    half, _ = diffusion.respace(diffusion.DiffusionConfig(T=T, beta_start=1e-3, beta_end=0.35), T // 2)
    r = G.sample_chain(_pinned_eps, _scaled_cost(jnp.ones(T + 1)), half, jnp.zeros(D), jnp.zeros(D),
                       jax.random.PRNGKey(0), cfg.replace(w=0.0), H=H)
    assert r.u_curve.shape == (T // 2,)


def test_relative_threshold_waits_for_the_ema_when_u_is_near_one():
    # Costs spread widely (scale large): softmax nearly one-hot, U ~ 1 at every step. A threshold
    # scaled by K fires at the first allowed step; one scaled by U~ waits for the EMA to settle.
    scale = np.full(T + 1, 1e3, np.float32)
    gamma, eps_rel = 0.5, 0.02

    def run(epsilon_scale):
        cfg = G.GuidanceConfig(K=K, w=0.0, lam=0.1, gamma=gamma, epsilon_rel=eps_rel,
                               epsilon_scale=epsilon_scale, start="dynamic")
        return G.sample_chain(_pinned_eps, _scaled_cost(jnp.asarray(scale)), SCHED, jnp.zeros(D), jnp.zeros(D),
                              jax.random.PRNGKey(0), cfg, H=H)

    fire_k, _ = _np_detector(scale, 0.1, gamma, eps_rel * K)
    fire_rel, us = _np_detector(scale, 0.1, gamma, eps_rel, relative=True)
    assert fire_rel < fire_k, (fire_k, fire_rel)  # the K-scaled rule fires within a step or two
    # constant U: |dU~|/U~ = (1 - g) g^(n-1) / (1 - g^n) first below eps_rel at the n-th step
    n = next(n for n in range(1, 100) if (1 - gamma) * gamma ** (n - 1) / (1 - gamma ** n) < eps_rel)
    assert fire_rel == T - n + 1, (fire_rel, n)
    assert int(run("K").start_step) == fire_k
    r = run("ema")
    assert int(r.start_step) == fire_rel
    np.testing.assert_allclose(np.asarray(r.u_curve), us, rtol=1e-4)


@pytest.mark.parametrize("gamma,eps_rel,scale_kind", [(0.5, 0.01, "K"), (0.7, 0.02, "K"), (0.5, 0.2, "ema")])
def test_replay_start_matches_the_chain(gamma, eps_rel, scale_kind):
    """The host replay of a recorded U curve fires where the chain's detector fired."""
    scale = _plateau_scale()
    cfg = G.GuidanceConfig(K=K, w=0.0, lam=0.1, gamma=gamma, epsilon_rel=eps_rel, epsilon_scale=scale_kind,
                           start="dynamic")
    r = G.sample_chain(_pinned_eps, _scaled_cost(jnp.asarray(scale)), SCHED, jnp.zeros(D), jnp.zeros(D),
                       jax.random.PRNGKey(0), cfg, H=H)
    u_from_T = np.asarray(r.u_curve)[::-1]
    s = int(r.start_step)
    assert s > 0
    assert G.replay_start(u_from_T, cfg, T) == s
    assert G.replay_start(u_from_T[: T - s + 1], cfg, T) == s  # the record's prefix is enough
    assert G.replay_start(u_from_T[: T - s], cfg, T) == 0  # one step short: not fired yet


def test_replay_start_flat_curve_is_the_ema_warmup():
    """U = 1 throughout (one-hot weights): the start is set by the EMA's warm-up alone."""
    cfg = G.GuidanceConfig(K=500, gamma=0.9, epsilon_rel=5e-3)
    s = G.replay_start(np.ones(256), cfg, 256)
    # closed form: the n-th EMA step (1 - g) g^(n-1) first drops below eps (1 - g^n) at n = 30
    n = next(n for n in range(1, 256) if 0.1 * 0.9 ** (n - 1) < 5e-3 * (1 - 0.9**n))
    assert s == 256 - n + 1 == 227
    assert G.replay_start(3.0 * np.ones(256), cfg, 256) == 227  # relative threshold: any constant level


def _np_fire_with_floor(us, gamma, eps_rel, floor):
    """Python reference of the gated relative rule on a U curve indexed t-1: first t < T with
    |U~_t - U~_{t+1}| < eps_rel U~_t and U~_t >= floor (0 if never)."""
    ema_prev = 0.0
    for t in range(T, 0, -1):
        ema = gamma * ema_prev + (1 - gamma) * us[t - 1]
        if t < T and abs(ema - ema_prev) < eps_rel * ema and ema >= floor:
            return t
        ema_prev = ema
    return 0


def test_uniformity_floor_skips_the_one_hot_warmup():
    """peak:X (min_uniformity_rel): the ungated rule fires where the EMA's warm-up flattens while the
    weights are still one-hot (U ~ 1, t >= 10); with a floor it fires on the plateau (t <= 9), as the
    numpy reference, the host replay and the hard soft-chain do; an unreachable floor never fires."""
    scale = np.where(np.arange(T + 1) >= 10, 100.0, 0.1).astype(np.float32)  # one-hot, then a spread
    gamma, eps_rel = 0.5, 0.05
    _, us = _np_detector(scale, 0.1, gamma, eps_rel, relative=True)
    assert us[9:].max() < 1.01 and us[:9].min() > 2.0  # one-hot above t = 10, spread on the plateau

    def cfg(rel):
        return G.GuidanceConfig(K=K, w=0.0, lam=0.1, gamma=gamma, epsilon_rel=eps_rel, start="dynamic",
                                min_uniformity_rel=rel)

    def run(c):
        return G.sample_chain(_pinned_eps, _scaled_cost(jnp.asarray(scale)), SCHED, jnp.zeros(D), jnp.zeros(D),
                              jax.random.PRNGKey(0), c, H=H)

    ungated = int(run(cfg(0.0)).start_step)
    assert ungated >= 10 and ungated == _np_fire_with_floor(us, gamma, eps_rel, 0.0)  # the warm-up artefact
    floor = 2.0 / K
    gated = int(run(cfg(floor)).start_step)
    want = _np_fire_with_floor(us, gamma, eps_rel, 2.0)
    assert 1 <= gated <= 9 and gated == want, (gated, want)
    assert G.replay_start(us[::-1], cfg(floor), T) == gated
    soft = G.sample_chain_soft(_pinned_eps, _scaled_cost(jnp.asarray(scale)), SCHED, jnp.zeros(D), jnp.zeros(D),
                               jax.random.PRNGKey(0), cfg(floor), H=H, hard=True)
    assert round(float(soft.start_step)) == gated
    relaxed = G.sample_chain_soft(_pinned_eps, _scaled_cost(jnp.asarray(scale)), SCHED, jnp.zeros(D), jnp.zeros(D),
                                  jax.random.PRNGKey(0), cfg(floor), H=H)
    assert float(relaxed.guide_mask[9:].max()) == 0.0  # the soft rule is gated too: no mass before the floor
    assert int(run(cfg(1.0)).start_step) == 0  # U~ never reaches K: guidance never starts
    assert G.variant("dynamic+rad+peak:0.05").min_uniformity_rel == 0.05
    with pytest.raises(ValueError, match="min_uniformity_rel"):
        G.GuidanceConfig(min_uniformity_rel=2.0)


@pytest.mark.parametrize("n", [2, 3])
def test_steps_per_iteration_gives_the_same_chain(n):
    """N steps per while iteration (fewer GPU predicate syncs) is the same chain bit for bit:
    the detector fires mid-iteration and the guided loop ends mid-iteration (T is not a multiple of n)."""
    scale = jnp.asarray(_plateau_scale())

    def run(cfg, key):
        return G.sample_chain(_pinned_eps, _scaled_cost(scale), SCHED, jnp.zeros(D), jnp.zeros(D), key, cfg, H=H)

    base = G.GuidanceConfig(K=K, w=0.05, lam=0.1, gamma=0.5, epsilon_rel=0.01, epsilon_scale="K", start="dynamic")
    key = jax.random.PRNGKey(3)
    r1 = jax.jit(run)(base, key)
    rn = jax.jit(run)(base.replace(steps_per_iteration=n), key)
    # the detector runs T - s + 1 bodies (the firing step is recomputed by the guided loop) and
    # the guided loop s: with T = 16 and s = 4 both stop mid-iteration for n = 2 (13) and n = 3
    assert int(r1.start_step) == 4, int(r1.start_step)
    for a, b in zip(jax.tree_util.tree_leaves(r1), jax.tree_util.tree_leaves(rn)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    with pytest.raises(ValueError, match="steps_per_iteration"):
        G.GuidanceConfig(steps_per_iteration=0)


def test_clip_xt_takes_the_gradient_at_the_clipped_state():
    """on="xt" with clip_xt: the gradient of J is evaluated at x_t clipped to the box (EDMP's
    convention) and only the interior rows are guided; without it, at x_t itself."""
    Hh, D = 6, 2
    x = jnp.linspace(-2.5, 2.5, 2 * Hh * D, dtype=jnp.float32).reshape(2, Hh, D)
    quad = lambda q, t: jnp.sum(q**2)  # gradient 2 q
    interior = np.ones((Hh, 1), np.float32)
    interior[[0, -1]] = 0.0
    for clip_xt, at in ((False, x), (True, jnp.clip(x, -1.0, 1.0))):
        cfg = G.GuidanceConfig(K=2, on="xt", clip_xt=clip_xt)
        chain = G._Chain(lambda xx, tt: jnp.zeros_like(xx), quad, SCHED, cfg, None, None, SCHED.T)
        g, _ = chain.guidance(x, jnp.zeros_like(x), jnp.asarray(10, jnp.int32))
        np.testing.assert_allclose(np.asarray(g), 2 * np.asarray(at) * interior[None], rtol=1e-6)
    with pytest.raises(ValueError, match="clip_xt"):
        G.GuidanceConfig(clip_xt=True)  # on="x0"


def test_step_space_radians_moves_the_radian_trajectory_by_w_dJ_dq():
    """step_space="radians": with q = unnormalize(x) = a x + b, the guidance direction in model space is
    (dJ/dx) / a^2 = (dJ/dq) / a, so the radian step a * dx is w dJ/dq; "model" keeps dJ/dx."""
    Hh, Dd = 5, 3
    a_ = jnp.asarray([2.0, 0.5, 1.0], jnp.float32)
    unnorm = lambda xx: a_ * xx + 0.3
    x = jnp.asarray(np.random.default_rng(1).normal(size=(2, Hh, Dd)), jnp.float32)
    quad = lambda q, t: 0.5 * jnp.sum(q**2)  # dJ/dq = q
    interior = np.ones((Hh, 1), np.float32)
    interior[[0, -1]] = 0.0
    out = {}
    for space in ("model", "radians"):
        cfg = G.GuidanceConfig(K=2, on="xt", step_space=space)
        chain = G._Chain(lambda xx, tt: jnp.zeros_like(xx), quad, SCHED, cfg, None, unnorm, SCHED.T)
        out[space] = np.asarray(chain.guidance(x, jnp.zeros_like(x), jnp.asarray(3, jnp.int32))[0])
    q = np.asarray(unnorm(x))
    np.testing.assert_allclose(out["model"], q * np.asarray(a_) * interior[None], rtol=1e-5)  # dJ/dx = a q
    np.testing.assert_allclose(out["radians"] * np.asarray(a_), q * interior[None], rtol=1e-5, atol=1e-7)
    assert G.variant("dynamic+rad", K=8) == G.GuidanceConfig(K=8, step_space="radians", w=G.PAPER_W)
    with pytest.raises(ValueError, match="step_space"):
        G.GuidanceConfig(step_space="rad")


def test_default_step_is_radians_and_variant_names_keep_the_model_space_reading():
    """Session 14 made the radian step the default; the variant names of the committed folders keep
    their reading: "dynamic" (and every base without "+rad") is the model-space step."""
    assert G.GuidanceConfig().step_space == "radians"
    for name in ("dynamic", "off", "fixed:32", "xt+xtclip", "ensemble", "dynamic+peak:0.05"):
        assert G.variant(name, K=8).step_space == "model", name
    assert G.variant("dynamic+rad", K=8) == G.GuidanceConfig(K=8, w=G.PAPER_W)
    assert G.variant("dynamic", K=8) == G.GuidanceConfig(K=8, step_space="model", w=G.PAPER_W)


def test_default_scale_is_the_paper_w_over_the_guides_and_variant_names_keep_the_paper_w():
    """Session 18 made w = 0.1 / 12 the default (K = 500 on v2 Both: 97.0 against 93.4% at w = 0.1, 13 / 0);
    the variant names of the committed folders keep the paper's w = 0.1 unless "+w:X" is given."""
    assert G.GuidanceConfig().w == G.DEFAULT_W == round(G.PAPER_W / G.NUM_GUIDES, 6) and G.PAPER_W == 0.1
    for name in ("dynamic", "dynamic+rad", "off", "fixed:32", "ensemble+rad", "xt:64+rad"):
        assert G.variant(name, K=8).w == G.PAPER_W, name
    assert G.variant("dynamic+rad+w:0.008333", K=8) == G.GuidanceConfig(K=8)  # the default planner, by name
    assert G.variant("fixed:64+w:0.02+rad", K=8).w == 0.02
    for bad in ("dynamic+w:abc", "dynamic+w:nan", "dynamic+w:"):
        with pytest.raises(ValueError, match="w:"):
            G.variant(bad, K=8)


def test_named_variants():
    V, M, W = G.variant, "model", G.PAPER_W  # the names' step space and scale (see the two tests above)
    assert V("dynamic", K=8) == G.GuidanceConfig(K=8, step_space=M, w=W)
    assert V("off", K=8).start == "off"
    assert V("fixed:64", K=8) == G.GuidanceConfig(K=8, start=64, step_space=M, w=W)
    assert V("xt:128", K=8) == G.GuidanceConfig(K=8, on="xt", start=128, step_space=M, w=W)
    assert V("xt+xtclip", K=8) == G.GuidanceConfig(K=8, on="xt", clip_xt=True, step_space=M, w=W)
    assert V("ensemble", K=24).mode == "ensemble" and V("single:3", K=8).mode == "single:3"
    assert V("fixed:32+clip+gclip:1.5", K=8) == G.GuidanceConfig(K=8, start=32, clip_x0=True, grad_clip=1.5,
                                                                  step_space=M, w=W)
    for bad in ("dynamc", "fixed:x", "dynamic+clipp"):
        with pytest.raises(ValueError, match="variant"):
            V(bad)
    with pytest.raises(ValueError, match="clip_xt"):
        V("dynamic+xtclip")



def test_the_guide_modifier_replaces_the_sum_by_one_guide_and_needs_a_guided_sum_base():
    """+guide:I (the MPD-style baseline's single cost): mode single:I on any guided base of the summed costs."""
    V, M, W = G.variant, "model", G.PAPER_W
    assert V("xt:64+guide:1", K=8) == G.GuidanceConfig(K=8, on="xt", start=64, mode="single:1", step_space=M, w=W)
    assert V("xt:64+guide:1+rad+w:0.1", K=8) == G.GuidanceConfig(K=8, on="xt", start=64, mode="single:1", w=0.1)
    assert V("dynamic+guide:0", K=8).mode == "single:0"
    for bad, match in (("ensemble+guide:1", "sum of costs"), ("off+guide:1", "sum of costs"),
                       ("single:2+guide:1", "sum of costs"), ("xt:64+guide:x", "guide index"),
                       ("xt:64+guide:-1", "guide index")):
        with pytest.raises(ValueError, match=match):
            V(bad, K=24)


def test_traced_fixed_start_is_the_static_chain_in_one_program():
    # with_traced_start moves an int start into a leaf: the same chain bit for bit, and one
    # compiled program for every start step (each static start compiles its own).
    traces = []

    def run(cfg, key):
        traces.append(cfg.start)  # runs only while tracing
        return G.sample_chain(gaussian_eps, _lin_cost, SCHED, MU[0], MU[-1], key, cfg, H=H)

    traced_fn = jax.jit(run)
    key = jax.random.PRNGKey(5)
    for s in (3, 7, 12):
        static = G.GuidanceConfig(K=K, w=0.3, start=s)
        ref = jax.jit(run)(static, key)
        got = traced_fn(G.with_traced_start(static), key)
        assert int(got.start_step) == int(ref.start_step) == s
        np.testing.assert_array_equal(np.asarray(got.trajectories), np.asarray(ref.trajectories))
        np.testing.assert_array_equal(np.asarray(got.guide_mask), np.asarray(ref.guide_mask))
    assert traces == [3, "fixed", 7, 12]  # three static traces, one traced (at the first call)


def test_with_traced_start_leaves_other_starts_alone():
    for cfg in (G.GuidanceConfig(K=4), G.GuidanceConfig(K=4, start="off"), G.GuidanceConfig(K=4, start="fixed",
                                                                                          fixed_start=9)):
        assert G.with_traced_start(cfg) is cfg
    c = G.with_traced_start(G.GuidanceConfig(K=4, start=0, on="xt"))
    assert (c.start, c.fixed_start, c.on) == ("fixed", 0.0, "xt")
    # every leaf is a float, so jax.grad over a whole config works
    g = jax.grad(lambda cfg: cfg.w * cfg.fixed_start + cfg.lam)(G.with_traced_start(G.GuidanceConfig(K=4, start=7, w=0.1)))
    assert (g.w, g.fixed_start, g.lam) == (7.0, 0.1, 1.0)
    with pytest.raises(ValueError, match="fixed_start"):
        G.GuidanceConfig(start="fixed", fixed_start=-1)


def test_ensemble_reads_j_from_the_guide_pass_with_the_same_gradient():
    """guide_cost_total: the guide function also returns J (aux), so a guided step needs no second cost_fn pass.
    The trajectories are the same bits as with the second pass; U_t on guided steps is cost_fn's to float order."""
    Ke = 24
    guide = _push_guide

    def guide_and_total(q, t, i):
        return guide(q, t, i), bump_cost(q, t)

    cfg = G.GuidanceConfig(K=Ke, w=0.1, start=16, mode="ensemble")
    key = jax.random.PRNGKey(2)
    old = jax.jit(lambda: G.sample_chain(gaussian_eps, bump_cost, SCHED, MU[0], MU[-1], key, cfg, H=H,
                                         guide_cost_fn=guide))()
    new = jax.jit(lambda: G.sample_chain(gaussian_eps, bump_cost, SCHED, MU[0], MU[-1], key, cfg, H=H,
                                         guide_cost_fn=guide_and_total, guide_cost_total=True))()
    np.testing.assert_array_equal(np.asarray(new.trajectories), np.asarray(old.trajectories))
    np.testing.assert_allclose(np.asarray(new.u_curve), np.asarray(old.u_curve), rtol=1e-5)
    assert int(new.start_step) == int(old.start_step) == 16

    # a J that differs from cost_fn's shows up in U_t on the guided steps only: the flag is what is read
    def guide_and_zero(q, t, i):
        return guide(q, t, i), jnp.zeros(())

    zero = jax.jit(lambda: G.sample_chain(gaussian_eps, bump_cost, SCHED, MU[0], MU[-1], key, cfg, H=H,
                                          guide_cost_fn=guide_and_zero, guide_cost_total=True))()
    np.testing.assert_array_equal(np.asarray(zero.trajectories), np.asarray(old.trajectories))
    np.testing.assert_allclose(np.asarray(zero.u_curve)[:16], Ke, rtol=1e-6)  # all J equal: U = K
    np.testing.assert_array_equal(np.asarray(zero.u_curve)[16:], np.asarray(old.u_curve)[16:])


# ----------------------------------------------------------------------------- lockstep chain (plan_batch's)


def test_lockstep_batch_equals_per_problem_while_chains():
    """vmapped over members whose detectors fire at different steps (one never), the lockstep scan gives each
    member its own `sample_chain`: the same start step, trajectories and U curve."""
    scales = np.stack([_plateau_scale(), np.where(np.arange(T + 1) % 2 == 0, 1e3, 1e-4), _plateau_scale() * 0 + 1e-3])
    scales = jnp.asarray(scales, jnp.float32)
    keys = jax.random.split(jax.random.PRNGKey(5), 3)
    cfg = G.GuidanceConfig(K=K, w=0.05, lam=0.1, gamma=0.5, epsilon_rel=0.01, epsilon_scale="K", start="dynamic")

    def run(fn, scale, key):
        return fn(_pinned_eps, _scaled_cost(scale), SCHED, jnp.zeros(D), jnp.zeros(D), key, cfg, H=H)

    rb = jax.jit(jax.vmap(lambda s, k: run(G.sample_chain_lockstep, s, k)))(scales, keys)
    assert rb.start_step.dtype == jnp.int32
    starts = [int(s) for s in rb.start_step]
    assert len(set(starts)) == 3 and 0 in starts, starts  # members really differ, one never guided
    single = jax.jit(lambda s, k: run(G.sample_chain, s, k))
    for p in range(3):
        rp = single(scales[p], keys[p])
        assert int(rp.start_step) == starts[p]
        np.testing.assert_allclose(np.asarray(rb.trajectories[p]), np.asarray(rp.trajectories), atol=1e-5)
        np.testing.assert_allclose(np.asarray(rb.u_curve[p]), np.asarray(rp.u_curve), rtol=1e-5)
        np.testing.assert_array_equal(np.asarray(rb.guide_mask[p]), np.asarray(rp.guide_mask))


@pytest.mark.parametrize("start", ["off", 16, "fixed"])
def test_lockstep_chain_equals_the_while_chain_for_fixed_starts_and_off(start):
    kw = {"fixed_start": 9.0} if start == "fixed" else {}
    cfg = G.GuidanceConfig(K=K, w=0.1, lam=0.5, gamma=0.5, epsilon_rel=0.02, start=start, **kw)
    key = jax.random.PRNGKey(3)
    a = jax.jit(lambda: G.sample_chain(gaussian_eps, bump_cost, SCHED, MU[0], MU[-1], key, cfg, H=H))()
    b = jax.jit(lambda: G.sample_chain_lockstep(gaussian_eps, bump_cost, SCHED, MU[0], MU[-1], key, cfg, H=H))()
    assert int(a.start_step) == int(b.start_step) == {"off": 0, 16: 16, "fixed": 9}[start]
    np.testing.assert_allclose(np.asarray(b.trajectories), np.asarray(a.trajectories), atol=1e-5)
    np.testing.assert_allclose(np.asarray(b.cost), np.asarray(a.cost), rtol=1e-5, atol=1e-7)


def test_lockstep_chain_keeps_x_where_an_unguided_step_has_no_finite_gradient():
    """Before its start a lockstep step computes the gradient and discards it: a non-finite one must not leak."""
    def nan_before_8(q, t):  # the cost and its gradient are not finite at t > 8, finite from the start on
        return bump_cost(q, t) * jnp.where(t > 8, jnp.inf, 1.0)

    cfg = G.GuidanceConfig(K=K, w=0.1, lam=0.5, gamma=0.5, epsilon_rel=0.02, start=8)
    key = jax.random.PRNGKey(1)
    r = jax.jit(lambda: G.sample_chain_lockstep(gaussian_eps, nan_before_8, SCHED, MU[0], MU[-1], key, cfg, H=H))()
    ref = jax.jit(lambda: G.sample_chain(gaussian_eps, nan_before_8, SCHED, MU[0], MU[-1], key, cfg, H=H))()
    assert np.all(np.isfinite(np.asarray(r.trajectories)))
    np.testing.assert_allclose(np.asarray(r.trajectories), np.asarray(ref.trajectories), atol=1e-5)


def test_lockstep_ensemble_reads_j_from_the_guide_pass():
    Ke = 24

    def guide_and_total(q, t, i):
        return _push_guide(q, t, i), bump_cost(q, t)

    cfg = G.GuidanceConfig(K=Ke, w=0.1, start=16, mode="ensemble")
    key = jax.random.PRNGKey(2)
    a = jax.jit(lambda: G.sample_chain(gaussian_eps, bump_cost, SCHED, MU[0], MU[-1], key, cfg, H=H,
                                       guide_cost_fn=guide_and_total, guide_cost_total=True))()
    b = jax.jit(lambda: G.sample_chain_lockstep(gaussian_eps, bump_cost, SCHED, MU[0], MU[-1], key, cfg, H=H,
                                                guide_cost_fn=guide_and_total, guide_cost_total=True))()
    np.testing.assert_allclose(np.asarray(b.trajectories), np.asarray(a.trajectories), atol=1e-5)
    np.testing.assert_allclose(np.asarray(b.u_curve), np.asarray(a.u_curve), rtol=1e-5)


def test_single_guide_reads_the_modes_index():
    assert G.GuidanceConfig(mode="single:7").single_guide == 7
    assert G.GuidanceConfig(mode="sum").single_guide is None
    assert G.GuidanceConfig(mode="ensemble").single_guide is None
    with pytest.raises(ValueError):
        _ = G.GuidanceConfig(mode="single:x").single_guide
