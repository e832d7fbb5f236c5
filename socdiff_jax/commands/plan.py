"""`socdiff plan PROBLEM --out TRAJECTORY`: plan one problem with the guided diffusion planner.

Writes the chosen trajectory as `socdiff.trajectory/1` JSON (with the plan's metadata) and
prints a summary. Exit status: 0 if the chosen candidate passed the mesh check, 1 if none
of the K did (the lowest-J candidate is still written), 3 for bad input, 4 on NaN.

Bad input (exit 3, message naming file and field, nothing written): a malformed problem
file (`scene.io.load_problem`), a start or goal configuration in collision, a goal pose out of
the arm's reach or one IK cannot reach, a bad model directory (`checkpoint.CheckpointError`),
option values that cannot plan (K < 1, lam <= 0, non-finite w), an --out that is a folder.
A NaN in the chosen trajectory is exit 4 and writes nothing.
"""
from __future__ import annotations

import sys


def add_step_space_argument(parser) -> None:
    """--step-space, shared by `socdiff plan` and `socdiff evaluate` (None: GuidanceConfig's default)."""
    parser.add_argument("--step-space", choices=("radians", "model"), default=None,
                        help="the guidance step's space: radians (default: the trajectory moves by w dJ/dq) or model "
                             "(w in the model's normalised units, the default before session 14)")


def retry_factors(value: str) -> tuple[float, ...]:
    """--retry-w's value: comma-separated factors > 0 of w ("" or "none": no retry), PlannerConfig.retry_w."""
    import argparse
    import math

    if value.strip().lower() in ("", "none"):
        return ()
    try:
        out = tuple(float(v) for v in value.split(","))
    except ValueError:
        out = ()
    if not out or not all(math.isfinite(f) and f > 0 for f in out):
        raise argparse.ArgumentTypeError(f"--retry-w must be comma-separated factors > 0 of w (e.g. 0.25), got {value!r}")
    return out


def add_retry_argument(parser) -> None:
    """--retry-w, shared by `socdiff plan` and `socdiff evaluate` (PlannerConfig.retry_w)."""
    parser.add_argument("--retry-w", type=retry_factors, default=(), metavar="F[,F...]",
                        help="where no candidate passes the final check, run the chain again at w times each factor "
                             "in turn, with a fresh key, and keep the first that passes (e.g. 0.25; not the paper's; "
                             "default: none)")
    parser.add_argument("--retry-steps", type=int, default=0, metavar="S",
                        help="the retries' chain steps, respaced over the model's T with the detector scaled "
                             "(default 0: the first attempt's chain; e.g. 32, about an eighth of a 256-step chain)")


def with_retry(pcfg, args, cli):
    """pcfg with --retry-w / --retry-steps (PlannerConfig.retry_w, retry_steps); InputError naming the option."""
    import dataclasses

    if not args.retry_w and not args.retry_steps:
        return pcfg
    if args.retry_steps and not args.retry_w:
        raise cli.InputError("--retry-steps needs --retry-w (the retries' factors of w, e.g. 1)")
    try:
        return dataclasses.replace(pcfg, retry_w=args.retry_w, retry_steps=args.retry_steps)
    except ValueError as exc:
        raise cli.InputError(f"--retry-steps: {exc}") from exc


def load_planner(model_dir, pcfg, args, cli):
    """The Planner of `socdiff plan` and `socdiff evaluate`: InputError for a missing model, and for
    --retry-steps past the model's T (Planner's ValueError; a bad model's CheckpointError is an InputError already)."""
    from socdiff_jax import planner

    try:
        return planner.Planner(model_dir=model_dir, cfg=pcfg)
    except FileNotFoundError as exc:
        raise cli.InputError(str(exc)) from exc
    except ValueError as exc:
        if isinstance(exc, cli.InputError) or not args.retry_steps:
            raise
        raise cli.InputError(f"--retry-steps: {exc}") from exc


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
                        help="denoising steps of the chain (default: the model's T, the paper's chain); fewer, "
                             "from 2, respace the chain over the model's noise levels, the detector's EMA and "
                             "threshold scaled to match (faster, not the paper's; --start then counts these steps)")
    parser.add_argument("--ik-device", choices=IK_DEVICES, default="auto",
                        help="where the goal pose's IK runs: auto (default: the host's cpu beside a GPU chain, "
                             "else the default device), default (the default device) or cpu "
                             "(PlannerConfig.ik_device; the same solver)")
    parser.add_argument("--start", type=_start, default="dynamic",
                        help="guidance start: dynamic, off, or a fixed step s (guidance at t <= s)")
    parser.add_argument("--on", choices=("x0", "xt"), default="x0", help="cost on x0_hat (paper) or on x_t")
    parser.add_argument("--variant", default=None, metavar="NAME",
                        help="a named planner variant instead of --start/--on, e.g. dynamic+rad, fixed:32+gclip:1, "
                             "dynamic%%norm, dynamic+rad%%obb (obstacles in their own frames), "
                             "dynamic+rad+w:0.008333+wsplit:0.25 (half of K at a quarter of w) (planner.variant_config; "
                             "--w and --lam still apply)")
    add_step_space_argument(parser)
    parser.add_argument("--w", type=float, default=None,
                        help="guidance scale (default 0.008333 = the paper's 0.1 / 12 guides, guidance.DEFAULT_W; "
                             "a --variant keeps its own: 0.1 unless +w:X)")
    add_retry_argument(parser)
    parser.add_argument("--lam", type=float, default=0.1, help="softmax temperature (default 0.1)")
    parser.add_argument("--model", default=None, help="model directory (default: the shipped model)")
    parser.add_argument("--seed", type=int, default=0, help="PRNG seed (same seed, same plan)")
    parser.add_argument("--quiet", action="store_true", help="no elapsed-time line while planning")
    parser.add_argument("--no-feasibility-check", action="store_true",
                        help="plan even if the start / goal collide or IK finds no exact goal")
    parser.set_defaults(func=run)


#: PlannerConfig.ik_device's values (planner.IK_DEVICES, kept here so the parser need not import jax).
IK_DEVICES = ("auto", "default", "cpu")


def with_ik_device(pcfg, ik_device: str):
    """pcfg with PlannerConfig.ik_device set (--ik-device of `socdiff plan` and `socdiff evaluate`)."""
    import dataclasses

    return pcfg if ik_device == pcfg.ik_device else dataclasses.replace(pcfg, ik_device=ik_device)


def given(**fields) -> dict:
    """The options given (not None), as keyword arguments: an option left out keeps the config's default (for
    --w and --step-space GuidanceConfig's, or a variant's own). Shared by `socdiff plan` and `socdiff evaluate`."""
    return {k: v for k, v in fields.items() if v is not None}


def respaced(p, pcfg, steps: int | None, model_flag, cli):
    """(planner, config) on a chain of `steps` respaced steps (--steps; None or the model's T: the default chain),
    the detector scaled by GuidanceConfig.with_sample_steps and the loaded model reused (`Planner.respaced`).
    InputError when steps exceeds the model's T or disagrees with a variant's own steps:N. Shared by `socdiff plan`
    and `socdiff evaluate`, which refuse steps < 2 first."""
    T = int(p.schedule.T)
    if steps is not None:
        if pcfg.guidance.sample_steps not in (0, steps):
            raise cli.InputError(f"--steps {steps} and the variant's steps:{pcfg.guidance.sample_steps} differ")
        if steps != T:  # T itself is the default chain; callers refuse steps < 2 before loading the model
            try:
                p = p.respaced(steps)
            except ValueError as exc:  # more steps than the model's T (Planner.respaced's bound)
                raise cli.InputError(f"--steps: {exc} (file {model_flag})") from exc
            pcfg = p.cfg
    if pcfg.guidance.sample_steps > T:
        raise cli.InputError(f"--variant: steps:{pcfg.guidance.sample_steps} exceeds the model's T={T}")
    return p, pcfg


def _check_options(args, cli) -> None:
    """InputError naming the option when a value cannot give a meaningful plan."""
    import math
    import pathlib

    if args.k < 1:
        raise cli.InputError(f"--k: {args.k} must be >= 1")
    if args.w is not None and not math.isfinite(args.w):
        raise cli.InputError(f"--w: {args.w} must be finite")
    if not (math.isfinite(args.lam) and args.lam > 0):
        raise cli.InputError(f"--lam: {args.lam} must be finite and > 0 (it divides the costs)")
    if not 0 <= args.seed < 2**32:
        raise cli.InputError(f"--seed: {args.seed} must be in [0, 2^32)")
    if args.steps is not None and args.steps < 2:
        raise cli.InputError(f"--steps: {args.steps} must be >= 2")
    if pathlib.Path(args.out).is_dir():
        raise cli.InputError(f"--out: {args.out} is a folder; give a file name")


def _check_feasible(p, spec, key, source) -> None:
    """InputError when the start / goal q collides, or the goal pose is out of reach or IK fails.

    IK runs with the planner's own goal key (the same split as `Planner.plan`), so the goal
    checked is the goal planned to.
    """
    import jax

    from socdiff_jax import cli
    from socdiff_jax.scene import io

    io.validate_feasible(spec, str(source))
    if spec.goal_q is None:
        key_ik, _ = jax.random.split(key)
        _, _, ok = p.goal(io.to_problem(spec), key_ik)
        if not ok:
            raise cli.InputError(f"{source}: field 'goal.pose': IK found no configuration reaching it "
                                 "(1 mm, 1 deg) within the joint limits; pass --no-feasibility-check to plan "
                                 "to the best try")


class _elapsed_bar:
    """A tqdm line that ticks the elapsed seconds while one opaque call runs (the jitted chain has no
    steps the host can see without a device-to-host callback per step, which would slow the GPU)."""

    def __init__(self, desc: str, enabled: bool):
        self.desc, self.enabled = desc, enabled and sys.stderr.isatty()

    def __enter__(self):
        if not self.enabled:
            return self
        import threading

        from tqdm import tqdm

        self.bar = tqdm(desc=self.desc + " (the first plan compiles)", bar_format="{desc}: {elapsed}", file=sys.stderr)
        self.stop = threading.Event()

        def tick():
            while not self.stop.wait(1.0):
                self.bar.refresh()

        self.thread = threading.Thread(target=tick, daemon=True)
        self.thread.start()
        return self

    def __exit__(self, *exc):
        if self.enabled:
            self.stop.set()
            self.thread.join()
            self.bar.close()
        return False


def run(args) -> int:
    import sys

    import jax
    import numpy as np

    from socdiff_jax import cli, guidance, planner
    from socdiff_jax.scene import io

    _check_options(args, cli)
    spec = io.load_problem(args.problem)
    if args.variant is None:
        pcfg = planner.PlannerConfig(guidance=guidance.GuidanceConfig(
            K=args.k, lam=args.lam, start=args.start, on=args.on, **given(step_space=args.step_space, w=args.w)))
    else:
        if (args.start, args.on, args.step_space) != ("dynamic", "x0", None):
            raise cli.InputError("--variant names the whole guidance setting: leave out --start/--on/--step-space")
        try:
            pcfg = planner.variant_config(args.variant, K=args.k, lam=args.lam, **given(w=args.w))
        except ValueError as exc:
            raise cli.InputError(f"--variant: {exc}") from exc
    pcfg = with_ik_device(pcfg, args.ik_device)
    pcfg = with_retry(pcfg, args, cli)
    p = load_planner(args.model, pcfg, args, cli)
    p, pcfg = respaced(p, pcfg, args.steps, args.model, cli)
    T = pcfg.guidance.sample_steps or int(p.schedule.T)  # the chain's steps from here on
    if isinstance(args.start, int) and args.start > T:
        raise cli.InputError(f"--start: {args.start} > the chain's {T} steps")
    key = jax.random.PRNGKey(args.seed)
    if not args.no_feasibility_check:
        _check_feasible(p, spec, key, args.problem)
    with _elapsed_bar(f"plan K={args.k}, T={T} on {jax.default_backend()}", not args.quiet):
        r = p.plan(spec, key)
    if not np.all(np.isfinite(r.trajectory)):
        # The guard: a NaN trajectory is never written (the planner prefers finite candidates, so one
        # reaches here only when no candidate is finite).
        print(f"socdiff plan: numerical failure: NaN/inf in the chosen trajectory of {args.problem} "
              f"(J finite for {int(np.sum(np.isfinite(r.costs)))} of {len(r.costs)} candidates); "
              "nothing written", file=sys.stderr)
        return cli.EXIT_NUMERICAL
    try:
        io.save_trajectory(
            args.out, r.trajectory, planner="socdiff_jax", success=bool(r.success), index=r.index,
            cost=float(r.costs[r.index]) if np.isfinite(r.costs[r.index]) else None, start_step=r.start_step,
            num_checked=r.num_checked, seed=args.seed, k=args.k, guidance_start=str(args.start), on=args.on,
            step_space=pcfg.guidance.step_space, w=float(pcfg.guidance.w), variant=args.variant,
            chain_steps=T, model_steps=int(p.schedule.T), timings=r.timings, problem=str(args.problem),
            attempts=int(r.attempts), w_factor=float(r.w_factor))
    except OSError as exc:
        raise cli.InputError(f"--out: cannot write {args.out} ({exc})") from None
    print(f"plan {args.problem}: {'success' if r.success else 'FAILED'}; {r.message}")
    print(f"  guidance start step {r.start_step} of T={T}; J min {np.min(r.costs):.4g}, "
          f"median {np.median(r.costs):.4g}; goal {'from IK' if r.goal_from_ik else 'given'}")
    if r.attempts > 1:
        print(f"  {r.attempts} chains run (retries at {', '.join(f'{f:g}' for f in pcfg.retry_w)} w); the plan is "
              + ("the first's" if r.w_factor == 1.0 and not r.success else f"the one at {r.w_factor:g} w"))
    print("  time " + ", ".join(f"{k} {v:.3f} s" for k, v in r.timings.items()) + f"; wrote {args.out}")
    return cli.EXIT_OK if r.success else cli.EXIT_FAILURE
