"""`socdiff train`: train (or resume) the temporal U-Net on expert trajectories."""
from __future__ import annotations

import argparse
import dataclasses


def _dims(text: str) -> tuple:
    try:
        dims = tuple(int(v) for v in text.replace(" ", "").split(",") if v)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"--dims wants comma-separated integers, got {text!r}") from exc
    if not dims:
        raise argparse.ArgumentTypeError("--dims is empty")
    return dims


def register(parser: argparse.ArgumentParser) -> None:
    # Defaults (None) are filled from train.TrainConfig in run(): importing jax here would
    # slow every other subcommand's start.
    parser.add_argument("--data", required=True, help="(N, 50, 7) trajectories: .h5 (hybrid_solutions / "
                        "global_solutions), .npy or .npz")
    parser.add_argument("--data-key", default=None, help="HDF5/npz field; 'all' = both HDF5 solution sets")
    parser.add_argument("--out", required=True, help="run directory (checkpoints, metrics.jsonl, model/)")
    parser.add_argument("--steps", type=int, default=None, help="default 2500 (paper)")
    parser.add_argument("--batch", type=int, default=None, help="default 16384 (paper)")
    parser.add_argument("--lr", type=float, default=None, help="default 0.008 (paper, SGD)")
    parser.add_argument("--optimizer", choices=("sgd", "adam"), default=None)
    parser.add_argument("--momentum", type=float, default=None, help="SGD momentum (0 = plain SGD; default 0.9)")
    parser.add_argument("--warmup", type=int, default=None)
    parser.add_argument("--lr-decay", choices=("constant", "cosine"), default=None)
    parser.add_argument("--grad-clip", type=float, default=None, help="global-norm clip, 0 = off (default 1.0)")
    parser.add_argument("--ema", type=float, default=None, help="EMA decay, 0 = off (default 0.999)")
    parser.add_argument("--dims", type=_dims, default=None, help="U-Net channels (default 32,64,128,256)")
    parser.add_argument("--dtype", choices=("float32", "bfloat16"), default=None, help="compute dtype")
    parser.add_argument("--T", type=int, default=None, help="diffusion steps (default 256)")
    parser.add_argument("--schedule", choices=("linear", "scaled_linear", "cosine"), default=None)
    parser.add_argument("--raw", action="store_true", help="train on raw radians instead of [-1, 1]")
    parser.add_argument("--seed", type=int, default=None)
    parser.add_argument("--log-every", type=int, default=None)
    parser.add_argument("--ckpt-every", type=int, default=None)
    parser.add_argument("--time-limit", type=float, default=None,
                        help="stop with a checkpoint after this many seconds (rerun to resume)")
    parser.add_argument("--no-resume", action="store_true", help="refuse to continue an existing run")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.set_defaults(func=run)


def run(args) -> int:
    from socdiff_jax import cli, diffusion, distributed, model, train

    try:
        # A multi-host job (SOCDIFF_COORDINATOR / _NUM_PROCESSES / _PROCESS_ID, docs/multihost.md)
        # must be joined before the first JAX computation; a no-op when they are unset.
        dist = distributed.initialize()
    except ValueError as exc:
        raise cli.InputError(f"environment: {exc}") from exc
    d = train.TrainConfig()

    def pick(value, default):
        return default if value is None else value

    try:
        mcfg = model.UNetConfig(dims=pick(args.dims, d.model.dims), dtype=pick(args.dtype, d.model.dtype))
        cfg = train.TrainConfig(
            model=mcfg,
            diffusion=diffusion.DiffusionConfig(T=pick(args.T, d.diffusion.T),
                                                kind=pick(args.schedule, d.diffusion.kind)),
            optimizer=pick(args.optimizer, d.optimizer), lr=pick(args.lr, d.lr),
            momentum=pick(args.momentum, d.momentum), warmup=pick(args.warmup, d.warmup),
            lr_decay=pick(args.lr_decay, d.lr_decay), grad_clip=pick(args.grad_clip, d.grad_clip) or None,
            batch=pick(args.batch, d.batch), steps=pick(args.steps, d.steps),
            ema_decay=pick(args.ema, d.ema_decay) or None, seed=pick(args.seed, d.seed),
            log_every=pick(args.log_every, d.log_every), ckpt_every=pick(args.ckpt_every, d.ckpt_every),
            normalise=not args.raw)
    except ValueError as exc:
        raise cli.InputError(f"command line: {exc}") from exc
    data = train.load_trajectories(args.data, args.data_key)
    if data.shape[1] != cfg.model.horizon:
        cfg = dataclasses.replace(cfg, model=dataclasses.replace(mcfg, horizon=data.shape[1]))
    try:
        s = train.train(cfg, data, args.out, resume=not args.no_resume, progress=not args.quiet,
                        time_limit_s=args.time_limit)
    except FloatingPointError as exc:
        print(f"socdiff train: {exc}; see {args.out}/metrics.jsonl (resume restarts from the last checkpoint)")
        return cli.EXIT_NUMERICAL
    if not dist.is_primary:
        return cli.EXIT_OK  # process 0 prints the report
    print(f"socdiff train: {args.out}")
    if dist.process_count > 1:
        print(f"  processes   {dist.process_count}, {dist.global_device_count} devices")
    print(f"  data        {args.data}: {data.shape[0]} trajectories x {data.shape[1]} waypoints")
    print(f"  model       dims {list(cfg.model.dims)}, {s.num_params:,} parameters, {cfg.model.dtype}")
    print(f"  diffusion   T={cfg.diffusion.T} {cfg.diffusion.kind}, "
          f"{'normalised [-1, 1]' if cfg.normalise else 'raw radians'}")
    print(f"  optimiser   {cfg.optimizer} lr {cfg.lr} batch {cfg.batch}, EMA {cfg.ema_decay}")
    print(f"  steps       {s.resumed_from} -> {s.steps} of {cfg.steps}"
          f"{' (stopped early: rerun the same command to resume)' if s.stopped_early else ''}")
    print(f"  loss        first logged {s.first_loss:.5f}, last logged {s.final_loss:.5f}")
    print(f"  speed       {s.samples_per_s:,.0f} samples/s, compile {s.compile_s:.1f} s, wall {s.wall_s:.1f} s")
    print(f"  model       {s.model_dir or '(no step taken: no export)'}")
    return cli.EXIT_OK
