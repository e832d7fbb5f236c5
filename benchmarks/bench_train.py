"""Time the training step (samples/s) and the unguided K x T reverse chain (the sampler's floor).

  python benchmarks/bench_train.py --batch 256 --steps 5            # CPU
  python benchmarks/bench_train.py --batch 16384 --steps 20 --chain  # GPU, paper batch
Writes benchmarks/results/bench_train_<host kind>_<time>.json.
"""
from __future__ import annotations

import argparse
import datetime
import json
import pathlib

import jax
import jax.numpy as jnp
import numpy as np

from socdiff_jax.provenance import commit, machine
from socdiff_jax import diffusion, model, train
from timing import time_calls


def time_train_step(cfg: train.TrainConfig, steps: int = 10, n_data: int = 4096, devices=None) -> dict:
    """Median seconds per jitted train iteration at cfg.batch, and samples/s, on synthetic data."""
    mesh = train.make_mesh(devices)
    repl = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec())
    rng = np.random.default_rng(0)
    data = jax.device_put(jnp.asarray(rng.uniform(-1, 1, (n_data, cfg.model.horizon, 7)), jnp.float32), repl)
    state = jax.device_put(train.init_state(cfg), repl)
    it = train.make_train_iteration(cfg, mesh)
    box = {"state": state}

    def step():
        box["state"], box["m"] = it(box["state"], data)
        jax.block_until_ready(box["m"])

    t = time_calls(step, steps, warmup=1)
    return {"batch": cfg.batch, "devices": mesh.devices.size, "compile_s": t.first_s, "step_s_median": t.median_s,
            "step_s_min": t.min_s, "samples_per_s": cfg.batch / t.median_s, "loss": float(box["m"]["loss"])}


def make_chain(mcfg: model.UNetConfig, schedule: diffusion.Schedule, K: int, H: int = 50):
    """jitted (params, start (7,), goal (7,), key) -> (K, H, 7): unguided DDPM chain t = T..1 in one scan."""

    def chain(params, start, goal, key):
        key, key_init = jax.random.split(key)
        x = diffusion.inpaint(jax.random.normal(key_init, (K, H, 7)), start, goal)

        def body(x, inp):
            t, k = inp
            eps = model.apply(params, mcfg, x, t)
            x = diffusion.reverse_step(schedule, x, t, eps, k, clip_x0=1.0)
            return diffusion.inpaint(x, start, goal), None

        ts = jnp.arange(schedule.T, 0, -1)
        x, _ = jax.lax.scan(body, x, (ts, jax.random.split(key, schedule.T)))
        return x

    return jax.jit(chain)


def time_reverse_chain(mcfg: model.UNetConfig, K: int = 500, T: int = 256, repeats: int = 5) -> dict:
    """Median seconds of the unguided K-sample, T-step reverse chain (random weights)."""
    schedule = diffusion.make_schedule(T)
    params = model.init_params(mcfg, jax.random.PRNGKey(0))
    if mcfg.param_dtype != "float32":
        params = model.cast_params(params, model.DTYPES[mcfg.param_dtype])
    fn = make_chain(mcfg, schedule, K, mcfg.horizon)
    start, goal = jnp.full((7,), -0.5), jnp.full((7,), 0.5)
    keys = iter(jax.random.split(jax.random.PRNGKey(1), repeats + 1))  # a new key each call
    t = time_calls(lambda: jax.block_until_ready(fn(params, start, goal, next(keys))), repeats, warmup=1)
    return {"K": K, "T": T, "compile_s": t.first_s, "chain_s_median": t.median_s, "chain_s_min": t.min_s}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--batch", type=int, default=256)
    p.add_argument("--steps", type=int, default=5, help="timed steps after the compile")
    p.add_argument("--dims", default="32,64,128,256")
    p.add_argument("--dtype", choices=("float32", "bfloat16"), default="float32")
    p.add_argument("--optimizer", choices=("sgd", "adam"), default="sgd")
    p.add_argument("--no-train", action="store_true", help="skip the training-step timing")
    p.add_argument("--chain", action="store_true", help="also time the unguided reverse chain")
    p.add_argument("--K", type=int, default=500)
    p.add_argument("--T", type=int, default=256)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--out", default=str(pathlib.Path(__file__).parent / "results"))
    args = p.parse_args(argv)

    mcfg = model.UNetConfig(dims=tuple(int(v) for v in args.dims.split(",")), dtype=args.dtype)
    cfg = train.TrainConfig(model=mcfg, diffusion=diffusion.DiffusionConfig(T=args.T), batch=args.batch,
                            optimizer=args.optimizer)
    res = {"machine": machine(), "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
           "commit": commit(), "jax": jax.__version__, "dims": list(mcfg.dims), "dtype": args.dtype,
           "num_params": model.count_params(jax.eval_shape(lambda k: model.init_params(mcfg, k),
                                                           jax.random.PRNGKey(0)))}
    if not args.no_train:
        res["train_step"] = time_train_step(cfg, args.steps)
        print(f"train step: batch {args.batch}: {res['train_step']['step_s_median'] * 1e3:.1f} ms, "
              f"{res['train_step']['samples_per_s']:,.0f} samples/s (compile {res['train_step']['compile_s']:.1f} s)")
    if args.chain:
        res["reverse_chain"] = time_reverse_chain(mcfg, args.K, args.T, args.repeats)
        print(f"reverse chain K={args.K} T={args.T}: {res['reverse_chain']['chain_s_median']:.3f} s "
              f"(compile {res['reverse_chain']['compile_s']:.1f} s)")
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    tag = res["machine"].split(":")[0]
    path = out / f"bench_train_{tag}_{datetime.datetime.now().strftime('%Y%m%dT%H%M%S')}.json"
    path.write_text(json.dumps(res, indent=2))
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
