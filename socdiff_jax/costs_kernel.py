"""A fused Pallas (Triton) kernel for the guidance cost's hot loop: the weighted overlap sum of
N robot boxes against G inflated copies of B obstacle boxes, and its gradient, in one pass.

XLA evaluates `costs._overlap_sum` and its hand-written VJP as several reductions over
(N, B) pair arrays per guide, each recomputing the pair terms; at K = 500 samples that is
launch- and memory-bound (benchmarks/NOTES.md). Here one program takes a block of robot
boxes, loops over the guides, and keeps the value and the six box-corner gradients in
registers: the pairs are never stored. It computes what the XLA path computes (same tie
rule: min/max ties split the gradient 1/2 : 1/2; a pair counts only where all three
overlaps are > 0); only the float summation order differs.

Written for ONE trajectory's boxes and vmapped by the caller (Pallas adds a grid axis per
vmap). On a CPU the kernel runs only in Pallas's interpreter (slow; for tests): the
costs pick it with `CostConfig(kernel="pallas")`, "auto" takes it on GPUs only.

Shapes: N robot boxes (rows), G guides of one kind, B obstacle boxes.
"""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

#: Coordinates of a dead (padding) box: it overlaps nothing, so it adds exactly 0.
_DEAD_LO, _DEAD_HI = 1.0e6, -1.0e6

#: Loop over the padded guide rows as well: the kernel before session 19, the same bits at 16 guide passes for
#: the 12 guides instead of 12. Read when a call is traced; only the "before" row of benchmarks/bench_chain_parts.py
#: (`--kernels pallas_padded`) sets it.
LOOP_PADDED_GUIDES = False


def _pow2(n: int) -> int:
    return 1 << max(0, int(n - 1).bit_length())


def _block_rows(b_pad: int) -> int:
    """Rows per program: about 2,048 pair terms in flight (registers), 16 rows at least."""
    return max(16, min(256, 2048 // b_pad))


def _kernel(*refs, num_guides: int, num_slices: int, with_grad: bool, skip_dead: bool = False):
    r = [refs[k][...] for k in range(6)]  # rl x, y, z, rh x, y, z: (BM,)
    o = refs[6:6 + 6 * num_slices]  # slice j: ol x, y, z, oh x, y, z at 6 j ..: (G, W) refs
    coef_ref = refs[6 + 6 * num_slices]  # (G, W): the guide's weight in every column, the same for every slice
    outs = refs[7 + 6 * num_slices:]
    rl, rh = r[:3], r[3:]
    acc_v = jnp.zeros_like(rl[0])
    acc_gl = [jnp.zeros_like(rl[0]) for _ in range(3)]
    acc_gh = [jnp.zeros_like(rl[0]) for _ in range(3)]
    for g in range(num_guides):
        c = coef_ref[g, :][None, :]  # (1, W)
        for j in range(num_slices):  # the obstacle columns, one slice after another
            ol = [o[6 * j + k][g, :] for k in range(3)]  # (W,)
            oh = [o[6 * j + 3 + k][g, :] for k in range(3)]
            d = [jnp.minimum(rh[k][:, None], oh[k][None, :]) - jnp.maximum(rl[k][:, None], ol[k][None, :])
                 for k in range(3)]  # (BM, W)
            live = (d[0] > 0) & (d[1] > 0) & (d[2] > 0)
            acc_v = acc_v + jnp.sum(jnp.where(live, d[0] * d[1] * d[2] * c, 0.0), axis=1)
            if not with_grad:
                continue

            def grad(accs, d=d, live=live, c=c, ol=ol, oh=oh):
                gl, gh = list(accs[:3]), list(accs[3:])
                for k in range(3):
                    w = jnp.where(live, d[(k + 1) % 3] * d[(k + 2) % 3] * c, 0.0)  # dV / d(overlap length k)
                    rhk, ohk = rh[k][:, None], oh[k][None, :]
                    rlk, olk = rl[k][:, None], ol[k][None, :]
                    sel_hi = jnp.where(rhk < ohk, 1.0, jnp.where(rhk == ohk, 0.5, 0.0))  # d min(rh, oh) / d rh
                    sel_lo = jnp.where(rlk > olk, 1.0, jnp.where(rlk == olk, 0.5, 0.0))  # d max(rl, ol) / d rl
                    gh[k] = gh[k] + jnp.sum(w * sel_hi, axis=1)
                    gl[k] = gl[k] - jnp.sum(w * sel_lo, axis=1)
                return (*gl, *gh)

            accs = (*acc_gl, *acc_gh)
            if skip_dead:
                # a block with no live pair adds exactly 0 to every gradient row: skip its products (one branch
                # for the whole program, so no divergence); the same sums where any pair is live
                any_live = jnp.max(jnp.max(jnp.where(live, 1.0, 0.0), axis=1), axis=0) > 0.0
                accs = jax.lax.cond(any_live, grad, lambda a: a, accs)
            else:
                accs = grad(accs)
            acc_gl, acc_gh = list(accs[:3]), list(accs[3:])
    outs[0][...] = acc_v
    if with_grad:
        for k in range(3):
            outs[1 + k][...] = acc_gl[k]
            outs[4 + k][...] = acc_gh[k]


def _pack_obstacles(o_lo: jax.Array, o_hi: jax.Array, coef: jax.Array, width: int):
    """(G, B, 3) x2, (G,) -> per slice of columns six (G', W) coordinate planes, padded dead, and one (G', W)
    plane of the weights (a dead box's column needs none: it is never live). width 0: one slice of W = a power of
    two >= B; else slices of `width` columns (a power of two)."""
    G, B = o_lo.shape[:2]
    Gp = _pow2(G)
    if width:
        W, ns = width, max(1, -(-B // width))
    else:
        W, ns = max(8, _pow2(B)), 1
    Bs = W * ns
    planes = [[] for _ in range(ns)]
    for arr, dead in ((o_lo, _DEAD_LO), (o_hi, _DEAD_HI)):
        for k in range(3):
            full = jnp.pad(arr[..., k], ((0, Gp - G), (0, Bs - B)), constant_values=dead)
            for j in range(ns):
                planes[j].append(full[:, j * W:(j + 1) * W])
    c = jnp.pad(jnp.broadcast_to(coef[:, None].astype(o_lo.dtype), (G, W)), ((0, Gp - G), (0, 0)))
    return [p for sl in planes for p in sl], c, Gp, W, ns


def _call(r_lo, r_hi, o_lo, o_hi, coef, *, with_grad: bool, interpret: bool, width: int = 0, skip_dead: bool = False):
    """Run the kernel on one set of rows: (N, 3) x2 boxes -> value (N,) [and grads (N, 3) x2]."""
    from jax.experimental import pallas as pl

    if width and (width & (width - 1)):
        raise ValueError(f"costs_kernel: the slice width must be a power of two, got {width}")
    N, G = r_lo.shape[0], o_lo.shape[0]
    planes, c, Gp, W, ns = _pack_obstacles(o_lo, o_hi, coef, width)
    BM = _block_rows(W)
    Np = -(-N // BM) * BM
    rows = []
    for arr, dead in ((r_lo, _DEAD_LO), (r_hi, _DEAD_HI)):
        for k in range(3):
            rows.append(jnp.pad(arr[:, k], (0, Np - N), constant_values=dead))
    dtype = r_lo.dtype
    n_out = 7 if with_grad else 1
    row_spec = pl.BlockSpec((BM,), lambda i: (i,))
    full_spec = pl.BlockSpec((Gp, W), lambda i: (0, 0))
    params = None
    if not interpret:
        from jax.experimental.pallas import triton as pltriton

        params = pltriton.CompilerParams(num_warps=4, num_stages=1)
    outs = pl.pallas_call(
        # The planes are padded to Gp rows (Triton's blocks are powers of two), but the loop visits only the
        # G real guides: a padded row would add exactly 0, so skipping it changes no bit (5 and 7 guides: 8 rows).
        functools.partial(_kernel, num_guides=Gp if LOOP_PADDED_GUIDES else G, num_slices=ns, with_grad=with_grad,
                          skip_dead=skip_dead),
        out_shape=[jax.ShapeDtypeStruct((Np,), dtype)] * n_out,
        grid=(Np // BM,),
        in_specs=[row_spec] * 6 + [full_spec] * (6 * ns + 1),
        out_specs=[row_spec] * n_out,
        interpret=interpret,
        compiler_params=params,
        name="socdiff_overlap_sum",
    )(*rows, *planes, c)
    outs = [x[:N] for x in outs]
    if not with_grad:
        return outs[0]
    return outs[0], jnp.stack(outs[1:4], -1), jnp.stack(outs[4:7], -1)


@functools.partial(jax.custom_vjp, nondiff_argnums=(5, 6, 7))
def weighted_overlap_sum(r_lo, r_hi, o_lo, o_hi, coef, interpret: bool = False, width: int = 0,
                         skip_dead: bool = False):
    """sum_g coef_g sum_{n, b} V(box_n, obstacle_gb): the fused kernel's value -> ().

    Args:
      r_lo, r_hi: (N, 3) robot boxes.
      o_lo, o_hi: (G, B, 3) obstacle boxes per guide; a box with lo > hi (dead) adds 0, so
        masked obstacles are passed dead (`dead_obstacles`).
      coef: (G,) weights of the guides.
      interpret: run in Pallas's interpreter (CPU tests).
      width: 0 sums the B obstacle columns in one block padded to a power of two, whose float
        summation order depends on B (so on the obstacle bucket). A power of two (16) sums them in
        slices of `width` columns, one after another. A slice of dead boxes then adds exactly 0, so a
        scene gives the same bits at every bucket, and bucket 48 costs 48 columns of work, not 64.
      skip_dead: in the gradient pass, skip a program's gradient products for a guide and slice whose pairs are
        all dead (a branch on the block, `lax.cond`): they add exactly 0, so the same values and gradients (the
        kernel alone: the same bits, test; inside a larger compiled program the compiler may contract multiply-adds
        otherwise, the last bits) (`CostConfig.kernel_skip_dead`, session 35; not yet timed on a GPU).
    """
    return jnp.sum(_call(r_lo, r_hi, o_lo, o_hi, coef,
                         with_grad=False, interpret=interpret, width=width))


def _fwd(r_lo, r_hi, o_lo, o_hi, coef, interpret, width, skip_dead):
    v, g_lo, g_hi = _call(r_lo, r_hi, o_lo, o_hi, coef,
                          with_grad=True, interpret=interpret, width=width, skip_dead=skip_dead)
    return jnp.sum(v), (g_lo, g_hi, o_lo, o_hi, coef)


def _bwd(interpret, width, skip_dead, res, ct):
    g_lo, g_hi, o_lo, o_hi, coef = res
    # Only the robot boxes get a gradient (the planner differentiates w.r.t. the trajectory);
    # obstacles and weights get zeros, which XLA drops.
    return (ct * g_lo, ct * g_hi, jnp.zeros_like(o_lo), jnp.zeros_like(o_hi), jnp.zeros_like(coef))


weighted_overlap_sum.defvjp(_fwd, _bwd)


def dead_obstacles(o_lo: jax.Array, o_hi: jax.Array, o_mask: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(G, B, 3) obstacle boxes with the masked ones (o_mask (B,) False) made dead (add exactly 0)."""
    m = o_mask[None, :, None]
    return (jnp.where(m, o_lo, jnp.asarray(_DEAD_LO, o_lo.dtype)),
            jnp.where(m, o_hi, jnp.asarray(_DEAD_HI, o_hi.dtype)))


def available() -> bool:
    """True where the compiled kernel can run (a CUDA GPU with Pallas's Triton backend)."""
    try:
        from jax.experimental.pallas import triton  # noqa: F401
    except ImportError:
        return False
    return jax.default_backend() == "gpu"


__all__ = ["available", "dead_obstacles", "weighted_overlap_sum"]
