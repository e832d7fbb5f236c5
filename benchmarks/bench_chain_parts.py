"""Where one plan's chain time goes: the U-Net and the costs, each alone, per step (#10).

Usage:
  python benchmarks/bench_chain_parts.py --set data/testsets/v1/global.h5 --out benchmarks/results/parts_X.json
      [--model DIR] [--k 500] [--steps 256] [--bucket 16] [--kernels xla,pallas] [--tag NAME]

Each row is the seconds per step of one piece of the chain, measured in one process, warm, median of
`--repeats` runs of a loop of `--steps` iterations:
  unet_call       one jitted U-Net forward at batch K, called from Python `steps` times (each waits):
                  dispatch and sync included, the worst case.
  unet_fori       the forward inside a fori_loop of static trip count (XLA knows the count).
  unet_while      the same inside a while_loop whose trip count is a traced argument (the chain's
                  loops are of this kind: each iteration reads its predicate back to the host).
  unet_fori_table unet_fori with the time projections precomputed for all steps (the chain's form since
                  session 6, `model.time_projections`), and that forward's kernel count.
  unet_fori_bf16  unet_fori with bfloat16 parameters and activations.
  cost_value_<k>  J of the K samples (costs value only: the detector's steps), fori_loop.
  cost_vg_<k>     J and dJ/dq (the guided steps), fori_loop, for each cost kernel (and its kernel count).
                  `pallas_padded` is the Pallas kernel as it was before session 19 (looping over the guide rows
                  padded to a power of two: 16 passes for the 12 guides), for an A/B in one process;
                  `pallas_s16` sums the obstacle columns in slices of 16 (CostConfig.kernel_slice = 16).
--mm dot swaps the FK's and AABBs' multiply-adds (transforms.small_mm) back to full-precision dots;
--aabb-grad autodiff swaps the robot AABBs' closed-form gradient back to autodiff's transpose of the FK.
The compiled U-Net forward's kernel count (fusions, custom calls, convolutions in the optimised HLO)
is reported beside, so seconds per kernel can be read off. XLA_FLAGS are recorded: run this script
once per flag set (command buffers on and off) on the same machine to compare.
"""
from __future__ import annotations

import argparse
import json
import os
import pathlib
import re
import sys

import jax
import jax.numpy as jnp
import numpy as np
from timing import time_calls

from socdiff_jax import costs as costs_lib
from socdiff_jax import costs_kernel
from socdiff_jax import evaluate as ev
from socdiff_jax import model as model_lib
from socdiff_jax import planner as planner_lib
from socdiff_jax.provenance import provenance


def _time(fn, repeats: int) -> float:
    """Median wall seconds of fn() (fn blocks until its result is ready); one warm-up call first."""
    return time_calls(fn, repeats, warmup=1).median_s


def kernel_count(compiled) -> dict:
    """Instructions of the optimised HLO that become GPU launches (an approximate count)."""
    txt = compiled.as_text()
    return {"fusion": len(re.findall(r"\bfusion\(", txt)),
            "custom_call": len(re.findall(r"\bcustom-call\(", txt)),
            "convolution": len(re.findall(r"\bconvolution\(", txt)),
            "hlo_lines": txt.count("\n")}


def unet_rows(m, K: int, H: int, steps: int, repeats: int) -> dict:
    params, cfg = m.params, m.model_cfg
    x0 = jax.random.normal(jax.random.PRNGKey(0), (K, H, 7), jnp.float32)
    tt = jnp.full((K,), 100, jnp.int32)

    def fwd(pr, c, x):
        return model_lib.apply(pr, c, x, tt)

    one = jax.jit(lambda pr, x: fwd(pr, cfg, x))
    compiled = one.lower(params, x0).compile()
    out = {"unet_kernels": kernel_count(compiled)}

    def calls():
        x = x0
        for _ in range(steps):
            x = one(params, x)
            x.block_until_ready()

    out["unet_call"] = _time(calls, max(1, repeats // 2)) / steps

    def fori(pr, c, x):
        return jax.lax.fori_loop(0, steps, lambda i, x: 0.5 * x + 0.1 * fwd(pr, c, x), x)

    f = jax.jit(lambda pr, x: fori(pr, cfg, x))
    out["unet_fori"] = _time(lambda: f(params, x0).block_until_ready(), repeats) / steps

    def wl(pr, x, n):
        def body(c):
            i, x = c
            return i + 1, 0.5 * x + 0.1 * fwd(pr, cfg, x)

        return jax.lax.while_loop(lambda c: c[0] < n, body, (jnp.int32(0), x))[1]

    w = jax.jit(wl)
    n = jnp.int32(steps)
    out["unet_while"] = _time(lambda: w(params, x0, n).block_until_ready(), repeats) / steps

    # the chain's form since session 6: the time projections of all steps computed once before the loop
    table = model_lib.time_projections(params, cfg, jnp.arange(1, 257, dtype=jnp.int32))

    def fori_table(pr, x):
        def body(i, x):
            row = {k: jax.lax.dynamic_slice_in_dim(v, i % 256, 1) for k, v in table.items()}
            return 0.5 * x + 0.1 * model_lib.apply(pr, cfg, x, tt, time_proj=row)

        return jax.lax.fori_loop(0, steps, body, x)

    ft = jax.jit(fori_table)
    out["unet_fori_table"] = _time(lambda: ft(params, x0).block_until_ready(), repeats) / steps
    out["unet_kernels_table"] = kernel_count(jax.jit(
        lambda pr, x: model_lib.apply(pr, cfg, x, tt, time_proj={k: v[:1] for k, v in table.items()})
    ).lower(params, x0).compile())

    import dataclasses

    cfg16 = dataclasses.replace(cfg, dtype="bfloat16", param_dtype="bfloat16")
    p16 = model_lib.cast_params(params, jnp.bfloat16)
    f16 = jax.jit(lambda pr, x: fori(pr, cfg16, x))
    out["unet_fori_bf16"] = _time(lambda: f16(p16, x0).block_until_ready(), repeats) / steps
    return out


def cost_inputs(p: planner_lib.Planner, spec, K: int, H: int):
    """One problem's packed obstacles and K noisy (H, 7) trajectories around its start: the costs' inputs."""
    problem = p._as_problem(spec)
    ob = p.obstacles(problem.scene)
    q0 = jnp.asarray(problem.start, jnp.float32)
    return ob, q0 + 0.3 * jax.random.normal(jax.random.PRNGKey(1), (K, H, 7), jnp.float32)


def add_common_args(ap: argparse.ArgumentParser) -> None:
    """The options this script and profile_parts.py share: set, output, model, K, horizon, obstacle bucket."""
    ap.add_argument("--set", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--model", default=None)
    ap.add_argument("--k", type=int, default=500)
    ap.add_argument("--horizon", type=int, default=50)
    ap.add_argument("--bucket", type=int, default=16)


def cost_rows(p: planner_lib.Planner, spec, K: int, H: int, steps: int, repeats: int, kernels, on_row=None) -> dict:
    """The costs' rows for each kernel form; on_row(rows so far) after each (a time limit keeps what ran)."""
    import dataclasses

    ob, x0 = cost_inputs(p, spec, K, H)
    out = {"obstacle_slots": int(ob.mask.shape[0]), "obstacles": int(np.sum(np.asarray(ob.mask)))}
    robot, boxes = p.robot, p.boxes
    for kern in kernels:
        # pallas_padded: the kernel looping over its padded guide rows too (before session 19), an A/B row
        costs_kernel.LOOP_PADDED_GUIDES = kern == "pallas_padded"
        base, _, width = kern.partition("_s")  # pallas_s16: the kernel summing slices of 16 obstacle columns
        if base == "pallas_padded" or (width and base == "pallas"):
            # on a CPU (a smoke run) the same program in Pallas's interpreter
            ccfg = dataclasses.replace(p.cfg.costs, kernel="pallas" if costs_kernel.available() else "interpret",
                                       kernel_slice=int(width or 0))
        else:
            ccfg = dataclasses.replace(p.cfg.costs, kernel=base, kernel_slice=int(width or 0))

        def val(x):
            return jax.vmap(lambda q: costs_lib.sum_of_costs(q, ob, 100, ccfg, robot, boxes))(x)

        def vg(x):
            return jax.vmap(lambda q: costs_lib.value_and_guidance_gradient(q, ob, 100, ccfg, robot, boxes))(x)

        fv = jax.jit(lambda x: jax.lax.fori_loop(0, steps, lambda i, x: x + 1e-6 * val(x)[:, None, None], x))
        fg = jax.jit(lambda x: jax.lax.fori_loop(0, steps, lambda i, x: x - 1e-3 * vg(x)[1], x))
        try:
            out[f"cost_vg_kernels_{kern}"] = kernel_count(jax.jit(vg).lower(x0).compile())
            out[f"cost_value_{kern}"] = _time(lambda: fv(x0).block_until_ready(), repeats) / steps
            out[f"cost_vg_{kern}"] = _time(lambda: fg(x0).block_until_ready(), repeats) / steps
        except Exception as exc:  # noqa: BLE001 (a kernel form that does not lower here: say so, time the others)
            out[f"cost_error_{kern}"] = f"{type(exc).__name__}: {str(exc)[:400]}"
        finally:
            costs_kernel.LOOP_PADDED_GUIDES = False
        if on_row is not None:
            on_row(out)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_common_args(ap)
    ap.add_argument("--steps", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--kernels", default="xla,pallas")
    ap.add_argument("--sections", default="unet,costs")
    ap.add_argument("--tag", default="default")
    ap.add_argument("--mm", default="small", choices=("small", "dot"),
                    help="small: the FK's and AABBs' products as multiply-adds (the code); dot: as full-precision "
                         "dots (the code before session 6), for an A/B in one machine")
    ap.add_argument("--aabb-grad", default="closed", choices=("closed", "autodiff"),
                    help="closed: the robot AABBs' closed-form gradient (the code); autodiff: the FK's transpose "
                         "(the code before session 6), for an A/B in one machine")
    a = ap.parse_args(argv)
    if a.aabb_grad == "autodiff":
        from socdiff_jax.robot import geometry

        geometry.link_box_aabbs = geometry.link_box_aabbs_autodiff
    if a.mm == "dot":
        from socdiff_jax import transforms

        transforms.small_mm = transforms.mm
        transforms.small_matvec = lambda A, v: transforms.einsum("...ij,...j->...i", A, v)
    out = pathlib.Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    res = dict(provenance(), tag=a.tag, xla_flags=os.environ.get("XLA_FLAGS", ""), mm=a.mm, aabb_grad=a.aabb_grad, k=a.k, steps=a.steps,
               devices=[str(d) for d in jax.devices()])

    def save():
        tmp = out.with_name(out.name + ".tmp")
        tmp.write_text(json.dumps(res, indent=1, default=str))
        os.replace(tmp, out)

    p = planner_lib.Planner(model_dir=a.model, cfg=planner_lib.PlannerConfig(obstacle_bucket=a.bucket))
    sections = a.sections.split(",")
    if "unet" in sections:
        res["unet"] = unet_rows(p.model, a.k, a.horizon, a.steps, a.repeats)
        print(json.dumps({"section": "unet", **res["unet"]}), flush=True)
        save()
    if "costs" in sections:
        spec = ev.load_problems(a.set, 1, select="spread")[0]
        def keep(rows):
            res["costs"] = dict(rows)
            save()

        res["costs"] = cost_rows(p, spec, a.k, a.horizon, a.steps, a.repeats, a.kernels.split(","), on_row=keep)
        print(json.dumps({"section": "costs", **res["costs"]}), flush=True)
        save()
    return 0


if __name__ == "__main__":
    sys.exit(main())
