"""Temporal U-Net epsilon model over joint-space trajectories (H waypoints x D joints).

The network follows the temporal U-Net family used by Diffuser / EDMP (written here
from the architecture description, not copied): 1-D convolutions over the waypoint
axis H with the D joints as input channels, residual blocks of
Conv1d(k) -> GroupNorm -> Mish, a sinusoidal time embedding
(sinusoid(dim) -> Dense(4 dim) -> Mish -> Dense(dim)) injected into every residual
block through Mish -> Dense(channels), down-sampling by stride-2 convolutions and
up-sampling by stride-2 transposed convolutions with skip connections. No scene or
goal input: start and goal are inpainted into x_t by the sampler.

Odd lengths (H = 50 -> 25 -> 13 -> 7): a stride-2 conv with kernel 3 and padding 1
gives ceil(L / 2) outputs; the transposed conv (kernel 4, stride 2, padding 1) gives
2 L outputs, which we crop at the end to the length of the skip connection it joins
(the extra sample beyond the last input waypoint is dropped). So any H >= 1 works with
no padding and no wasted compute; `skip_lengths(H, levels)` lists the lengths.

Layout per level i (dims[i] channels, dims = (32, 64, 128, 256) by default):
  down i: ResBlock(c_in -> dims[i]) x num_res_blocks, then stride-2 conv unless last.
  mid:    ResBlock(dims[-1]) x 2.
  up i (i = levels-2 .. 0): concat skip of level i+1, ResBlock(2 dims[i+1] -> dims[i]),
          ResBlock(dims[i]) x (num_res_blocks - 1), transposed conv x2 then crop.
  out:    Conv1dBlock(dims[0], k) -> Conv1d(D, k=1).
The skip of level 0 is not used (as in Diffuser) unless `full_res_skip`; the decoder's
last up-sample returns to length H.
"""
from __future__ import annotations

import dataclasses
import math

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

#: dtype names accepted in UNetConfig (kept as strings so the config is JSON-able).
DTYPES = {"float32": jnp.float32, "bfloat16": jnp.bfloat16, "float16": jnp.float16}


@dataclasses.dataclass(frozen=True)
class UNetConfig:
    """Temporal U-Net hyper-parameters.

    Attributes:
      dims: channels per resolution level; (32,64,128,256) ~ 3.8M params,
        EDMP's (32,64,128,256,512,512) ~ 30M.
      horizon: H, waypoints per trajectory (informational; the net accepts any H).
      transition_dim: D, joints per waypoint (input and output channels).
      kernel_size: temporal conv kernel of the residual blocks.
      groups: GroupNorm groups (every entry of dims must be divisible by it).
      time_dim: sinusoidal time-embedding width (the MLP's hidden width is 4x).
      num_res_blocks: residual blocks per level (the decoder gets the same count).
      dtype: compute dtype name ("float32" or "bfloat16").
      param_dtype: parameter dtype name.
      full_res_skip: also join the finest level's skip (one more ResBlock before the output).
        Off = EDMP/Diffuser's layout, whose full-resolution features reach the output only
        through the down/up-sampling path (the tiny tests learn faster with it on).
    """

    dims: tuple = (32, 64, 128, 256)
    horizon: int = 50
    transition_dim: int = 7
    kernel_size: int = 5
    groups: int = 8
    time_dim: int = 32
    num_res_blocks: int = 2
    dtype: str = "float32"
    param_dtype: str = "float32"
    full_res_skip: bool = False

    def __post_init__(self):
        object.__setattr__(self, "dims", tuple(int(d) for d in self.dims))
        if len(self.dims) < 1:
            raise ValueError("UNetConfig.dims must have at least one level")
        for d in self.dims:
            if d % self.groups:
                raise ValueError(f"UNetConfig.dims entry {d} not divisible by groups={self.groups}")
        if self.dtype not in DTYPES or self.param_dtype not in DTYPES:
            raise ValueError(f"UNetConfig dtype/param_dtype must be one of {sorted(DTYPES)}")
        if self.num_res_blocks < 1:
            raise ValueError("UNetConfig.num_res_blocks must be >= 1")

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["dims"] = list(self.dims)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "UNetConfig":
        names = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: (tuple(v) if k == "dims" else v) for k, v in d.items() if k in names})


#: EDMP's network size (about 30M parameters).
EDMP_DIMS = (32, 64, 128, 256, 512, 512)


def skip_lengths(horizon: int, levels: int) -> list[int]:
    """Sequence length at each resolution level: L_{i+1} = ceil(L_i / 2)."""
    lengths = [horizon]
    for _ in range(levels - 1):
        lengths.append((lengths[-1] + 1) // 2)
    return lengths


def mish(x):
    """Mish activation x * tanh(softplus(x))."""
    return x * jnp.tanh(jax.nn.softplus(x))


def sinusoidal_embedding(t: jax.Array, dim: int) -> jax.Array:
    """(K,) timesteps -> (K, dim) [sin | cos] features at geometric frequencies 1 .. 1e-4."""
    half = dim // 2
    scale = math.log(10000.0) / max(half - 1, 1)
    freqs = jnp.exp(-scale * jnp.arange(half, dtype=jnp.float32))
    arg = t.astype(jnp.float32)[:, None] * freqs[None, :]
    return jnp.concatenate([jnp.sin(arg), jnp.cos(arg)], axis=-1)


class Conv1dBlock(nn.Module):
    """Conv1d(k, same padding) -> GroupNorm -> Mish on (K, L, C)."""

    features: int
    kernel_size: int
    groups: int
    dtype: jnp.dtype
    param_dtype: jnp.dtype

    @nn.compact
    def __call__(self, x):
        pad = self.kernel_size // 2
        x = nn.Conv(self.features, (self.kernel_size,), padding=[(pad, pad)],
                    dtype=self.dtype, param_dtype=self.param_dtype)(x)
        x = nn.GroupNorm(num_groups=self.groups, dtype=self.dtype, param_dtype=self.param_dtype)(x)
        return mish(x)


class ResidualTemporalBlock(nn.Module):
    """Two Conv1dBlocks with the time embedding added after the first; 1x1-conv residual."""

    features: int
    kernel_size: int
    groups: int
    dtype: jnp.dtype
    param_dtype: jnp.dtype

    @nn.compact
    def __call__(self, x, temb, proj=None):
        """proj: this block's time projection Dense(mish(temb)), (K or 1, C), when precomputed
        (`time_projections`); then temb is not used and the Dense is not applied here."""
        kw = dict(dtype=self.dtype, param_dtype=self.param_dtype)
        h = Conv1dBlock(self.features, self.kernel_size, self.groups, **kw)(x)
        if proj is None:
            proj = nn.Dense(self.features, **kw)(mish(temb))
        # (K, C) time features broadcast over the waypoint axis.
        h = h + proj[:, None, :]
        h = Conv1dBlock(self.features, self.kernel_size, self.groups, **kw)(h)
        if x.shape[-1] != self.features:
            x = nn.Conv(self.features, (1,), **kw)(x)
        return h + x


class TemporalUNet(nn.Module):
    """Epsilon network: (K, H, D) noisy trajectories and (K,) timesteps -> (K, H, D)."""

    cfg: UNetConfig

    @nn.compact
    def __call__(self, x: jax.Array, t: jax.Array, time_proj: dict | None = None) -> jax.Array:
        """time_proj: every block's precomputed time projection (`time_projections`), keyed by
        block name; then t only sets shapes and the time MLP is not run."""
        cfg = self.cfg
        K, H, D = x.shape
        assert D == cfg.transition_dim, (x.shape, cfg.transition_dim)
        assert t.shape == (K,), (t.shape, K)
        dtype, pdtype = DTYPES[cfg.dtype], DTYPES[cfg.param_dtype]
        kw = dict(dtype=dtype, param_dtype=pdtype)
        blk = dict(kernel_size=cfg.kernel_size, groups=cfg.groups, **kw)

        temb = None
        if time_proj is None:
            with jax.named_scope("time_mlp"):
                temb = sinusoidal_embedding(t, cfg.time_dim)
                temb = nn.Dense(4 * cfg.time_dim, **kw)(temb)
                temb = nn.Dense(cfg.time_dim, **kw)(mish(temb))
        count = [0]

        def res_block(c, h):
            # the names Flax gives by itself, written out so that a precomputed projection finds its block
            name = f"ResidualTemporalBlock_{count[0]}"
            count[0] += 1
            proj = None if time_proj is None else time_proj[name]
            return ResidualTemporalBlock(c, name=name, **blk)(h, temb, proj)

        h = x.astype(dtype)
        levels = len(cfg.dims)
        lengths = skip_lengths(H, levels)
        skips = []
        for i, c in enumerate(cfg.dims):
            for _ in range(cfg.num_res_blocks):
                h = res_block(c, h)
            assert h.shape[1] == lengths[i], (h.shape, lengths)
            skips.append(h)
            if i < levels - 1:
                # ceil(L/2) outputs: odd lengths need no padding.
                h = nn.Conv(c, (3,), strides=(2,), padding=[(1, 1)], **kw)(h)

        for _ in range(2):
            h = res_block(cfg.dims[-1], h)

        for i in reversed(range(levels - 1)):
            h = jnp.concatenate([h, skips[i + 1]], axis=-1)
            for _ in range(cfg.num_res_blocks):
                h = res_block(cfg.dims[i], h)
            # 2L outputs, cropped to the finer level's length (drops the sample past the end).
            h = nn.ConvTranspose(cfg.dims[i], (4,), strides=(2,), padding=[(2, 2)], **kw)(h)
            h = h[:, : lengths[i]]

        if cfg.full_res_skip and levels > 1:
            h = res_block(cfg.dims[0], jnp.concatenate([h, skips[0]], axis=-1))
        h = Conv1dBlock(cfg.dims[0], **blk)(h)
        out = nn.Conv(D, (1,), **kw)(h)
        assert out.shape == (K, H, D), out.shape
        return out


def init_params(cfg: UNetConfig, key: jax.Array) -> dict:
    """Initial parameters of TemporalUNet(cfg) (shapes do not depend on H)."""
    H = 8
    x = jnp.zeros((1, H, cfg.transition_dim), jnp.float32)
    t = jnp.ones((1,), jnp.int32)
    # Eager on purpose: under XLA:CPU a jitted init compiles far slower than eager dispatch.
    return TemporalUNet(cfg).init(key, x, t)["params"]


def time_projections(params: dict, cfg: UNetConfig, t: jax.Array) -> dict:
    """Every residual block's time projection Dense(mish(time_mlp(t))) for steps t (n,): name -> (n, C).

    The same operations as the network's own time path (flax.linen.Dense: inputs, kernel and bias
    in the compute dtype, a dot, the bias), outside it: a sampler computes the table for all T steps
    once, before its loop, and passes one row per step to `apply(..., time_proj=...)`, so the loop
    body runs none of the time path's kernels (about 3 per block).
    """
    dtype = DTYPES[cfg.dtype]

    def dense(p, x):
        return jnp.dot(x.astype(dtype), p["kernel"].astype(dtype)) + p["bias"].astype(dtype)

    temb = sinusoidal_embedding(jnp.asarray(t), cfg.time_dim)
    temb = dense(params["Dense_1"], mish(dense(params["Dense_0"], temb)))
    return {name: dense(p["Dense_0"], mish(temb)) for name, p in params.items()
            if name.startswith("ResidualTemporalBlock_")}


def apply(params: dict, cfg: UNetConfig, x: jax.Array, t: jax.Array, time_proj: dict | None = None) -> jax.Array:
    """Predicted noise eps for x (H, D) with t (), or x (K, H, D) with t (K,) or (); float32 out.

    t is the diffusion step in the 1..T convention of `socdiff_jax.diffusion`. time_proj: the rows
    of `time_projections` for this step ((1, C) or (K, C) per block); then t only sets shapes.
    """
    single = x.ndim == 2
    xb = x[None] if single else x
    assert xb.ndim == 3, x.shape
    t = jnp.asarray(t)
    tb = jnp.broadcast_to(t, (xb.shape[0],)) if t.ndim == 0 else t
    assert tb.shape == (xb.shape[0],), (t.shape, x.shape)
    eps = TemporalUNet(cfg).apply({"params": params}, xb, tb, time_proj).astype(jnp.float32)
    return eps[0] if single else eps


def count_params(params) -> int:
    """Total number of scalar parameters."""
    return int(sum(np.prod(p.shape) for p in jax.tree_util.tree_leaves(params)))


def cast_params(params, dtype) -> dict:
    """Every floating parameter cast to dtype (e.g. jnp.bfloat16 for a compact export)."""
    return jax.tree_util.tree_map(
        lambda p: p.astype(dtype) if jnp.issubdtype(p.dtype, jnp.floating) else p, params)
