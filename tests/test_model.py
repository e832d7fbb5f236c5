"""Temporal U-Net: shapes for H=50 and H=8, parameter counts against a hand formula."""
import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from socdiff_jax import model

TINY = model.UNetConfig(dims=(8, 16), horizon=8)


def _reference_count(cfg: model.UNetConfig) -> int:
    """Parameter count of the architecture in the module docstring, counted by hand."""
    k, D, E = cfg.kernel_size, cfg.transition_dim, cfg.time_dim

    def conv(cin, cout, kk):
        return kk * cin * cout + cout

    def gn(c):
        return 2 * c

    def res(cin, cout):
        n = conv(cin, cout, k) + gn(cout) + conv(cout, cout, k) + gn(cout) + E * cout + cout
        return n + (conv(cin, cout, 1) if cin != cout else 0)

    n = (E * 4 * E + 4 * E) + (4 * E * E + E)  # time MLP
    cin = D
    for i, c in enumerate(cfg.dims):
        for _ in range(cfg.num_res_blocks):
            n += res(cin, c)
            cin = c
        if i < len(cfg.dims) - 1:
            n += conv(c, c, 3)
    n += 2 * res(cfg.dims[-1], cfg.dims[-1])
    for i in reversed(range(len(cfg.dims) - 1)):
        n += res(2 * cfg.dims[i + 1], cfg.dims[i])
        n += (cfg.num_res_blocks - 1) * res(cfg.dims[i], cfg.dims[i])
        n += conv(cfg.dims[i], cfg.dims[i], 4)
    if cfg.full_res_skip and len(cfg.dims) > 1:
        n += res(2 * cfg.dims[0], cfg.dims[0])
    n += conv(cfg.dims[0], cfg.dims[0], k) + gn(cfg.dims[0]) + conv(cfg.dims[0], D, 1)
    return n


def _shape_count(cfg):
    shapes = jax.eval_shape(lambda k: model.init_params(cfg, k), jax.random.PRNGKey(0))
    return model.count_params(shapes)


@pytest.mark.parametrize("dims,full", [((8, 16), False), ((8, 16), True), ((32, 64, 128, 256), False),
                                       (model.EDMP_DIMS, False)])
def test_param_count_matches_hand_formula(dims, full):
    cfg = model.UNetConfig(dims=dims, full_res_skip=full)
    assert _shape_count(cfg) == _reference_count(cfg)


def test_param_counts_of_named_sizes():
    # Brief: default ~4M, EDMP's ~30M.
    assert 3.5e6 < _shape_count(model.UNetConfig()) < 4.5e6
    assert 28e6 < _shape_count(model.UNetConfig(dims=model.EDMP_DIMS)) < 32e6


def test_skip_lengths_odd():
    assert model.skip_lengths(50, 4) == [50, 25, 13, 7]
    assert model.skip_lengths(50, 6) == [50, 25, 13, 7, 4, 2]


@pytest.fixture(scope="module")
def tiny_params():
    return model.init_params(TINY, jax.random.PRNGKey(0))


_apply = jax.jit(model.apply, static_argnums=1)


@pytest.mark.parametrize("H", [50, 8])
def test_output_shapes_and_single_equals_batched(tiny_params, H):
    x = jnp.asarray(np.random.default_rng(1).normal(size=(3, H, 7)), jnp.float32)
    x = x.at[2].set(x[0])
    t = jnp.array([1, 7, 30])
    eps = _apply(tiny_params, TINY, x, t)
    assert eps.shape == (3, H, 7) and eps.dtype == jnp.float32
    assert np.all(np.isfinite(eps))
    # Same input, different t: the time embedding reaches the output.
    assert not np.allclose(eps[0], eps[2], atol=1e-4)
    # GroupNorm must act per sample: one sample alone gives the same answer.
    one = _apply(tiny_params, TINY, x[1], t[1])
    assert one.shape == (H, 7)
    np.testing.assert_allclose(one, eps[1], rtol=1e-5, atol=1e-5)


@pytest.mark.slow
def test_output_depends_on_time_and_every_waypoint(tiny_params):
    H = 8
    x = jax.random.normal(jax.random.PRNGKey(2), (H, 7))
    assert not np.allclose(model.apply(tiny_params, TINY, x, 1), model.apply(tiny_params, TINY, x, 20))
    # Receptive field covers the trajectory: output at waypoint 0 reacts to waypoint H-1.
    jac = jax.jacrev(lambda y: model.apply(tiny_params, TINY, y, 5)[0])(x)
    assert np.abs(jac[:, H - 1]).max() > 0


@pytest.mark.slow
def test_bfloat16_compute(tiny_params):
    cfg = model.UNetConfig(dims=(8, 16), horizon=8, dtype="bfloat16")
    x = jax.random.normal(jax.random.PRNGKey(3), (2, 8, 7))
    ref = model.apply(tiny_params, TINY, x, jnp.array([3, 9]))
    out = model.apply(tiny_params, cfg, x, jnp.array([3, 9]))
    assert out.dtype == jnp.float32
    np.testing.assert_allclose(out, ref, atol=0.1 * float(jnp.abs(ref).max()) + 0.05)


def test_config_round_trip_and_validation():
    cfg = model.UNetConfig(dims=(16, 32, 64), kernel_size=3)
    assert model.UNetConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ValueError):
        model.UNetConfig(dims=(12,))


@pytest.mark.parametrize("dtype", ["float32", "bfloat16"])
def test_precomputed_time_projections_equal_the_network_path(dtype):
    """apply(..., time_proj=rows of time_projections) equals apply(...) with t (to float32 rounding)
    although the table is computed at another batch; the parameter names are those of a plain init."""
    import jax
    import jax.numpy as jnp

    from socdiff_jax import model as M

    cfg = M.UNetConfig(dims=(8, 16), horizon=8, groups=4, time_dim=8, num_res_blocks=1, dtype=dtype)
    params = M.init_params(cfg, jax.random.PRNGKey(0))
    names = sorted(k for k in params if k.startswith("ResidualTemporalBlock_"))
    assert names == [f"ResidualTemporalBlock_{i}" for i in range(len(names))]
    table = M.time_projections(params, cfg, jnp.arange(1, 33, dtype=jnp.int32))
    assert sorted(table) == names
    x = jax.random.normal(jax.random.PRNGKey(1), (5, 8, 7))
    for t in (1, 17, 32):
        tt = jnp.full((5,), t, jnp.int32)
        ref = M.apply(params, cfg, x, tt)
        got = M.apply(params, cfg, x, tt, time_proj={k: v[t - 1:t] for k, v in table.items()})
        # bit-identical on Intel CPUs; on an AMD EPYC the two programs round apart by about 1e-6
        tol = 1e-5 if dtype == "float32" else 0.0
        np.testing.assert_allclose(np.asarray(got, np.float32), np.asarray(ref, np.float32), rtol=tol, atol=tol)
