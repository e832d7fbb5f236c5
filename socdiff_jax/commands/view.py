"""`socdiff view PROBLEM [TRAJECTORY | --plan]`: a web viewer (viser) of a problem and its plan.

Shows the obstacles, the target / negative volumes, the Panda's collision meshes playing the
trajectory, every candidate's gripper path coloured by cost (--plan) and the U_t curve with
the chosen guidance start step (--plan). Open the printed URL in a browser; Ctrl-C stops.
"""
from __future__ import annotations


def register(parser) -> None:
    parser.add_argument("problem", help="problem JSON (socdiff.problem/1), or a .jsonl / .h5 set with --index")
    parser.add_argument("trajectory", nargs="?", default=None, help="trajectory JSON (socdiff.trajectory/1) to play")
    parser.add_argument("--index", type=int, default=0, help="problem index within a problem set")
    parser.add_argument("--expert", action="store_true", help="play the test set's expert solution (.h5 sets)")
    parser.add_argument("--plan", action="store_true", help="plan the problem now (shipped model) and show all K")
    parser.add_argument("--k", type=int, default=64, help="with --plan: parallel samples K (default 64, CPU-friendly)")
    parser.add_argument("--steps", type=int, default=None, help="with --plan: diffusion steps; must equal the model's T")
    parser.add_argument("--model", default=None, help="with --plan: model directory (default: the shipped model)")
    parser.add_argument("--seed", type=int, default=0, help="with --plan: PRNG seed")
    parser.add_argument("--host", default="127.0.0.1", help="address to serve on (0.0.0.0: every interface)")
    parser.add_argument("--port", type=int, default=8080, help="port (the next free one if taken)")
    parser.add_argument("--fps", type=float, default=10.0, help="playback waypoints per second")
    parser.add_argument("--duration", type=float, default=None, help="serve this many seconds, then exit")
    parser.add_argument("--screenshot", default=None, metavar="PNG",
                        help="load the page in headless Chromium, save a screenshot and exit")
    parser.add_argument("--step", type=int, default=0, help="with --screenshot: the waypoint shown (-1: the last)")
    parser.add_argument("--no-block", action="store_true", help="start, print the URL, stop and exit (smoke test)")
    parser.set_defaults(func=run)


def load_problem_arg(path: str, index: int):
    """A ProblemSpec from a .json file, or entry `index` of a problem set / test set (InputError otherwise)."""
    import pathlib

    from socdiff_jax.cli import InputError
    from socdiff_jax.scene import io

    if pathlib.Path(path).suffix == ".json":
        return io.load_problem(path)
    from socdiff_jax import evaluate

    if evaluate.is_testset_file(path):
        specs = evaluate.load_testset(path)
    else:
        specs = io.load_problem_set(path)
    if not 0 <= index < len(specs):
        raise InputError(f"{path}: --index {index} outside [0, {len(specs)})")
    return specs[index]


def expert_trajectory(path: str, index: int):
    """(H, 7) expert solution of test-set row `index` (hybrid_solutions for revised sets, else global)."""
    import h5py
    import numpy as np

    from socdiff_jax import evaluate
    from socdiff_jax.cli import InputError

    if not evaluate.is_testset_file(path):
        raise InputError(f"{path}: --expert needs a test-set HDF5 file (with global_solutions)")
    from socdiff_jax.data.testsets import read_solutions

    def row(sols):
        if not 0 <= index < sols.shape[0]:
            raise InputError(f"{path}: --index {index} outside [0, {sols.shape[0]})")
        return np.asarray(sols[index], np.float64)

    with h5py.File(path, "r") as f:
        key = "hybrid_solutions" if f.attrs.get("rule", "") in ("hybrid", "both") else "global_solutions"
        side = f.attrs.get("solutions_file")
        if key in f:  # solutions inside the file: read only the one row
            return row(f[key])
    sols = read_solutions(path, side).get(key) if side else None  # solutions="archive": beside the file
    if sols is None:
        raise InputError(f"{path}: field '{key}': missing dataset")
    return row(sols)


def _trajectory_meta(path: str) -> dict:
    import json

    with open(path) as f:
        d = json.load(f)
    return {k: v for k, v in d.items() if k not in ("format", "waypoints")}


def build_from_args(args):
    """The ViewScene the arguments ask for (plans when --plan)."""
    import numpy as np

    from socdiff_jax import cli
    from socdiff_jax.scene import io
    from socdiff_jax.viewer import build_view

    spec = load_problem_arg(args.problem, args.index)
    title = f"{spec.scene_type} / {spec.problem_type} ({args.problem})"
    if sum([bool(args.trajectory), bool(args.plan), bool(args.expert)]) > 1:
        raise cli.InputError(f"{args.problem}: give one of TRAJECTORY, --plan, --expert")
    if args.expert:
        traj = expert_trajectory(args.problem, args.index)
        return build_view(spec, traj, title=title, summary=[f"expert solution, row {args.index}, H = {traj.shape[0]}"])
    if not args.plan:
        traj = io.load_trajectory(args.trajectory) if args.trajectory else None
        summary = []
        start_step = -1
        if args.trajectory:
            meta = _trajectory_meta(args.trajectory)
            summary.append(f"trajectory {args.trajectory}: H = {traj.shape[0]}")
            if "success" in meta:
                summary.append(f"planner success: {meta['success']}")
            if isinstance(meta.get("start_step"), int):
                start_step = int(meta["start_step"])
                summary.append(f"guidance start step s = {start_step}")
        return build_view(spec, traj, start_step=start_step, title=title, summary=summary)

    import jax

    from socdiff_jax import guidance, planner
    from socdiff_jax.viewer import plan_with_candidates

    if args.k < 1:
        raise cli.InputError(f"--k: {args.k} must be >= 1")
    try:
        p = planner.Planner(model_dir=args.model,
                            cfg=planner.PlannerConfig(guidance=guidance.GuidanceConfig(K=args.k)))
    except FileNotFoundError as exc:
        raise cli.InputError(str(exc)) from exc
    T = int(p.schedule.T)
    if args.steps is not None and args.steps != T:
        raise cli.InputError(f"--steps: {args.steps} differs from the model's T={T} (model {args.model or 'default'})")
    print(f"planning {args.problem} with K={args.k}, T={T} ...", flush=True)
    r, cands = plan_with_candidates(p, spec, jax.random.PRNGKey(args.seed))
    summary = [r.message, f"guidance start step s = {r.start_step} of T = {T}",
               "time: " + ", ".join(f"{k} {v:.2f} s" for k, v in r.timings.items())]
    print(f"plan: {'success' if r.success else 'FAILED'}; {r.message}")
    return build_view(spec, r.trajectory, candidates=cands, costs=np.asarray(r.costs), chosen=r.index,
                      u_curve=np.asarray(r.u_curve), start_step=r.start_step, title=title, summary=summary)


def run(args) -> int:
    import sys

    import numpy as np

    from socdiff_jax import cli
    from socdiff_jax.viewer import serve

    view = build_from_args(args)
    if not np.all(np.isfinite(view.trajectory)):
        print(f"socdiff view: NaN in the trajectory to play ({args.problem})", file=sys.stderr)
        return cli.EXIT_NUMERICAL
    if args.screenshot:
        from socdiff_jax.viewer import browser

        if browser.find_chromium() is None:
            print("socdiff view: --screenshot needs chromium on PATH (Debian: apt-get install -y chromium)",
                  file=sys.stderr)
            return cli.EXIT_FAILURE
        browser.screenshot_view(view, args.screenshot, port=args.port, step=args.step)
        print(f"wrote {args.screenshot}")
        return 0
    viewer = serve(view, host=args.host, port=args.port, fps=args.fps)
    print(f"socdiff view: serving {view.title} at {viewer.url}", flush=True)
    try:
        if not args.no_block:
            viewer.wait(args.duration)
    finally:
        viewer.stop()
    return 0
