"""`socdiff evaluate --set global|both|hybrid|FILE`: plan, check and score a problem set.

Writes OUT/results_XXXX.jsonl (one per chunk, atomically), OUT/summary.json and OUT/summary.md,
and prints the summary tables. Rerunning the same command resumes after the last finished
chunk; `--time-limit S` stops cleanly before a chunk that would end after S seconds (then
rerun to go on). Exit status: 0 when the run ran (complete or stopped by the time limit;
read summary.json "complete"), 3 for bad input.
"""
from __future__ import annotations

import argparse
import dataclasses


def _start(value: str):
    from socdiff_jax.commands.plan import _start as plan_start

    return plan_start(value)


def _check_workers(value: str):
    if value == "auto":
        return value
    try:
        return int(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--check-workers must be auto or a count, got {value!r}") from None


def _mode(value: str) -> str:
    if value in ("sum", "ensemble", "off"):
        return value
    if value.startswith("single:"):
        try:
            i = int(value.split(":", 1)[1])
        except ValueError:
            i = -1
        if i >= 0:
            return value
    raise argparse.ArgumentTypeError(f"--mode must be sum, ensemble, single:<i> or off, got {value!r}")


def register(parser) -> None:
    from socdiff_jax.evaluate import DEFAULT_TESTSETS_DIR

    parser.add_argument("--set", required=True, help="global, both, hybrid (in --testsets-dir) or a problem-set file")
    parser.add_argument("--n", type=int, default=None, help="evaluate N problems (default: all; see --select)")
    parser.add_argument("--order-bucket", type=int, default=0, metavar="M",
                        help="chunk problems in order of their obstacle count rounded up to M (a chunk runs at its "
                             "largest scene's size, so like-sized chunks are faster); 0 keeps the set's order")
    parser.add_argument("--interleave", action="store_true",
                        help="plan in bit-reversed order, so a run stopped early (--time-limit) has scored an evenly "
                             "spread sample of the set, scene mix kept (with --order-bucket: sorted within blocks)")
    parser.add_argument("--select", choices=("first", "spread"), default="first",
                        help="with --n: the first N problems, or N evenly spaced ones (keeps the set's scene mix)")
    parser.add_argument("--testsets-dir", default=DEFAULT_TESTSETS_DIR,
                        help=f"folder of global.h5 / both.h5 / hybrid.h5, or a build name: v1, v2, pilot "
                             f"(default {DEFAULT_TESTSETS_DIR}; found from any working directory)")
    parser.add_argument("--out", default=None, help="evaluation folder (default runs/evaluate/<set>)")
    parser.add_argument("--chunk", type=int, default=8, help="problems per chunk / plan_batch call (default 8)")
    parser.add_argument("--time-limit", type=float, default=None,
                        help="seconds; stop before a chunk that would end later (rerun to resume)")
    parser.add_argument("--k", type=int, default=500, help="parallel samples K (default 500)")
    parser.add_argument("--steps", type=int, default=None,
                        help="denoising steps of the chain (default: the model's T, the paper's chain); fewer, "
                             "from 2, respace it with the detector scaled, as `socdiff plan --steps` (not the "
                             "paper's chain; a folder resumes only with the same steps)")
    parser.add_argument("--ik-device", choices=("auto", "default", "cpu"), default="auto",
                        help="where the goals' IK runs: auto (default: the host's cpu beside a GPU chain, else the "
                             "default device), default or cpu (PlannerConfig.ik_device; not compared on resume, "
                             "each call's run.json entry keeps it)")
    parser.add_argument("--check-workers", type=_check_workers, default="auto", metavar="N",
                        help="worker processes for each chunk's final mesh checks, one problem a job: auto "
                             "(default: none on a CPU-only machine, else one per core but one, at most 8), or N "
                             "(0: in this process; PlannerConfig.check_workers; the same answers, not compared "
                             "on resume)")
    parser.add_argument("--start", type=_start, default="dynamic",
                        help="guidance start: dynamic, off, or a fixed step s (guidance at t <= s)")
    parser.add_argument("--on", choices=("x0", "xt"), default="x0", help="cost on x0_hat (paper) or on x_t")
    parser.add_argument("--mode", type=_mode, default="sum", help="sum, ensemble, single:<i> or off (no guidance)")
    parser.add_argument("--variant", default=None, metavar="NAME",
                        help="a named planner variant instead of --start/--on/--mode, e.g. dynamic+rad, "
                             "fixed:32+gclip:1, dynamic%%norm, dynamic+rad%%obb (obstacles in their own frames), "
                             "dynamic+rad+w:0.008333+wsplit:0.25 (half of K at a quarter of w) "
                             "(planner.variant_config; --w and --lam still apply)")
    from socdiff_jax.commands.plan import add_step_space_argument

    add_step_space_argument(parser)
    parser.add_argument("--w", type=float, default=None,
                        help="guidance scale (default 0.008333 = the paper's 0.1 / 12 guides, guidance.DEFAULT_W; "
                             "a --variant keeps its own: 0.1 unless +w:X)")
    from socdiff_jax.commands.plan import add_retry_argument

    add_retry_argument(parser)
    parser.add_argument("--lam", type=float, default=0.1, help="softmax temperature (default 0.1)")
    parser.add_argument("--model", default=None, help="model directory (default: the shipped model)")
    parser.add_argument("--seed", type=int, default=0, help="PRNG seed of the run")
    parser.add_argument("--goal-q", action="store_true",
                        help="give the planner the stored goal configuration (default: the goal pose, IK in the planner)")
    parser.add_argument("--save-trajectories", action="store_true", help="keep chosen trajectories in the records")
    parser.add_argument("--no-resume", action="store_true", help="discard finished chunks in OUT and start over")
    parser.add_argument("--worker", type=_worker, default=None, metavar="I/N",
                        help="this process is worker I of N sharing OUT (run N such commands, I = 0..N-1, e.g. on "
                             "one GPU): it plans chunks c with c %% N == I; their plan times are then throughput")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.set_defaults(func=run)


def _worker(value: str) -> tuple[int, int]:
    from socdiff_jax.evaluate import parse_worker

    try:
        return parse_worker(value)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"--{exc}") from exc


def run(args) -> int:
    import pathlib
    import time

    t_call = time.perf_counter()  # --time-limit counts from here: loading and model set-up included

    import jax

    from socdiff_jax import cli
    from socdiff_jax import evaluate as ev
    from socdiff_jax.commands.plan import (
        given,
        load_planner,
        respaced,
        with_ik_device,
        with_retry,
    )

    if args.chunk < 1:
        raise cli.InputError(f"--chunk: {args.chunk} must be >= 1")
    if args.k < 1:
        raise cli.InputError(f"--k: {args.k} must be >= 1")
    if args.n is not None and args.n < 1:
        raise cli.InputError(f"--n: {args.n} must be >= 1")
    if args.steps is not None and args.steps < 2:
        raise cli.InputError(f"--steps: {args.steps} must be >= 2")
    cfg = ev.EvaluateConfig(set=args.set, n=args.n, select=args.select, chunk=args.chunk, testsets_dir=args.testsets_dir,
                            time_limit=args.time_limit, k=args.k, start=args.start, on=args.on, mode=args.mode,
                            w=args.w, lam=args.lam,
                            model_dir=args.model, seed=args.seed, use_goal_q=args.goal_q,
                            save_trajectories=args.save_trajectories, variant=args.variant,
                            **given(step_space=args.step_space))
    if args.variant is not None and (args.start, args.on, args.mode, args.step_space) != ("dynamic", "x0", "sum", None):
        raise cli.InputError("--variant names the whole guidance setting: leave out --start/--on/--mode/--step-space")
    path = cfg.set_path()
    problems = ev.load_problems(path, cfg.n, use_goal_q=cfg.use_goal_q, select=cfg.select)
    if not problems:
        raise cli.InputError(f"{path}: no problems")
    name = cfg.set if cfg.set in ev.NAMED_SETS else pathlib.Path(cfg.set).stem
    if name.strip(".") == "":  # a set file named '...jsonl' must not make runs/evaluate/.. the folder
        name = "set"
    out = pathlib.Path(args.out) if args.out else pathlib.Path("runs") / "evaluate" / name
    try:
        pcfg = cfg.planner_config()
    except ValueError as exc:
        raise cli.InputError(f"--{'variant' if args.variant else 'start/--on/--mode'}: {exc}") from exc
    pcfg = with_ik_device(pcfg, args.ik_device)
    if args.check_workers != "auto" and args.check_workers < 0:
        raise cli.InputError(f"--check-workers: {args.check_workers} must be >= 0")
    pcfg = with_retry(dataclasses.replace(pcfg, check_workers=args.check_workers), args, cli)
    p = load_planner(cfg.model_dir, pcfg, args, cli)
    T = int(p.schedule.T)
    p, pcfg = respaced(p, pcfg, args.steps, cfg.model_dir, cli)
    S = pcfg.guidance.sample_steps or T  # the chain's steps
    if isinstance(cfg.start, int) and cfg.start > S:
        raise cli.InputError(f"--start: {cfg.start} > the chain's {S} steps" + ("" if S == T else f" (--steps {S})"))
    meta = {"set": name, "set_file": str(path), **cfg.planner_meta(), "T": T}
    if S != T:  # the respaced chain and its scaled detector (the folder's planner record holds them too)
        meta.update(chain_steps=S, gamma=float(pcfg.guidance.gamma), epsilon_rel=float(pcfg.guidance.epsilon_rel))
    left = None if cfg.time_limit is None else cfg.time_limit - (time.perf_counter() - t_call)
    try:
        summary = ev.evaluate(problems, p, jax.random.PRNGKey(cfg.seed), out, chunk=cfg.chunk,
                              resume=not args.no_resume, progress=not args.no_progress,
                              time_limit=left, dt=cfg.dt, save_trajectories=cfg.save_trajectories,
                              meta=meta, order_bucket=args.order_bucket, interleave=args.interleave,
                              worker=args.worker)
    except ValueError as exc:  # a resume that does not match the folder's run
        raise cli.InputError(str(exc)) from exc
    finally:
        close = getattr(p, "close", None)  # the check workers, if any (a duck-typed planner may have none)
        if close is not None:
            close()
    print(ev.print_table(summary))
    if summary["overall"]["errors"]:
        print(f"socdiff evaluate: {summary['overall']['errors']} problems raised errors (see 'error' in {out}/results_*.jsonl)")
    if not summary["complete"]:
        print(f"socdiff evaluate: stopped after {summary['problems_done']} of {summary['problems_total']} problems "
              f"(--time-limit {cfg.time_limit}); rerun the same command to resume")
    print(f"wrote {out}/summary.json, {out}/summary.md")
    return cli.EXIT_OK
