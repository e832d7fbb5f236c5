"""`socdiff plan PROBLEM --out TRAJECTORY`: plan one problem with the guided diffusion planner.

Writes the chosen trajectory as `socdiff.trajectory/1` JSON (with the plan's metadata) and
prints a summary. Exit status: 0 if the chosen candidate passed the mesh check, 1 if none
of the K did (the lowest-J candidate is still written), 3 for bad input, 4 on NaN.
"""
from __future__ import annotations


def _start(value: str):
    if value in ("dynamic", "off"):
        return value
    try:
        s = int(value)
    except ValueError:
        s = -1
    if s < 0:
        import argparse

        raise argparse.ArgumentTypeError(f"--start must be dynamic, off or a step >= 0, got {value!r}")
    return s


def register(parser) -> None:
    parser.add_argument("problem", help="problem JSON file (socdiff problem format)")
    parser.add_argument("--out", required=True, help="trajectory JSON to write (socdiff.trajectory/1)")
    parser.add_argument("--k", type=int, default=500, help="parallel samples K (default 500)")
    parser.add_argument("--steps", type=int, default=None,
                        help="diffusion steps T; must equal the model's (default: the model's)")
    parser.add_argument("--start", type=_start, default="dynamic",
                        help="guidance start: dynamic, off, or a fixed step s (guidance at t <= s)")
    parser.add_argument("--on", choices=("x0", "xt"), default="x0", help="cost on x0_hat (paper) or on x_t")
    parser.add_argument("--w", type=float, default=0.1, help="guidance scale (default 0.1)")
    parser.add_argument("--lam", type=float, default=0.1, help="softmax temperature (default 0.1)")
    parser.add_argument("--model", default=None, help="model directory (default: the shipped model)")
    parser.add_argument("--seed", type=int, default=0, help="PRNG seed (same seed, same plan)")
    parser.set_defaults(func=run)


def run(args) -> int:
    import jax
    import numpy as np

    from socdiff_jax import cli, guidance, planner
    from socdiff_jax.scene import io

    spec = io.load_problem(args.problem)
    if args.k < 1:
        raise cli.InputError(f"--k: {args.k} must be >= 1")
    gcfg = guidance.GuidanceConfig(K=args.k, w=args.w, lam=args.lam, start=args.start, on=args.on)
    try:
        p = planner.Planner(model_dir=args.model, cfg=planner.PlannerConfig(guidance=gcfg))
    except FileNotFoundError as exc:
        raise cli.InputError(str(exc)) from exc
    T = int(p.schedule.T)
    if args.steps is not None and args.steps != T:
        raise cli.InputError(f"--steps: {args.steps} differs from the model's T={T} (file {args.model})")
    if isinstance(args.start, int) and args.start > T:
        raise cli.InputError(f"--start: {args.start} > T={T}")
    r = p.plan(spec, jax.random.PRNGKey(args.seed))
    if not np.all(np.isfinite(r.trajectory)):
        print(f"socdiff plan: NaN in the planned trajectory ({args.problem})")
        return cli.EXIT_NUMERICAL
    io.save_trajectory(
        args.out, r.trajectory, planner="socdiff_jax", success=bool(r.success), index=r.index,
        cost=float(r.costs[r.index]), start_step=r.start_step, num_checked=r.num_checked, seed=args.seed,
        k=args.k, guidance_start=str(args.start), on=args.on, timings=r.timings, problem=str(args.problem))
    print(f"plan {args.problem}: {'success' if r.success else 'FAILED'}; {r.message}")
    print(f"  guidance start step {r.start_step} of T={T}; J min {np.min(r.costs):.4g}, "
          f"median {np.median(r.costs):.4g}; goal {'from IK' if r.goal_from_ik else 'given'}")
    print("  time " + ", ".join(f"{k} {v:.3f} s" for k, v in r.timings.items()) + f"; wrote {args.out}")
    return cli.EXIT_OK if r.success else cli.EXIT_FAILURE
