"""`socdiff render PROBLEM [TRAJECTORY] --out FILE.png|FILE.gif [--frames N]`: draw a problem and a plan.

PNG: one still (MuJoCo: the robot at the trajectory's end, translucent poses along it and the
gripper path; matplotlib: a stick-figure drawing). GIF: the robot playing the trajectory,
N frames evenly spaced in time (MuJoCo only). MuJoCo renders offscreen through EGL or OSMesa
(`MUJOCO_GL=egl|osmesa`; Debian: `apt-get install -y libosmesa6`); `--backend auto` falls
back to matplotlib for a PNG when neither works.
"""
from __future__ import annotations

import sys


def register(parser) -> None:
    parser.add_argument("problem", help="problem JSON file (socdiff.problem/1), or a .jsonl / .h5 set with --index")
    parser.add_argument("trajectory_pos", nargs="?", default=None, metavar="TRAJECTORY",
                        help="trajectory JSON (socdiff.trajectory/1) to draw")
    parser.add_argument("--out", required=True, help="output file: .png (still) or .gif (animation)")
    parser.add_argument("--trajectory", default=None, help="trajectory JSON (same as the positional TRAJECTORY)")
    parser.add_argument("--expert", action="store_true", help="draw the test set's expert solution (.h5 sets)")
    parser.add_argument("--index", type=int, default=0, help="problem index within a problem set")
    parser.add_argument("--frames", type=int, default=30, help="GIF frames (default 30)")
    parser.add_argument("--fps", type=float, default=10.0, help="GIF frames per second (default 10)")
    parser.add_argument("--ghosts", type=int, default=4, help="PNG: translucent poses along the trajectory (default 4)")
    parser.add_argument("--width", type=int, default=640, help="image width, pixels (MuJoCo; default 640)")
    parser.add_argument("--height", type=int, default=480, help="image height, pixels (MuJoCo; default 480)")
    parser.add_argument("--backend", choices=("auto", "mujoco", "matplotlib"), default="auto",
                        help="auto (default): MuJoCo if offscreen GL works, else matplotlib (PNG only)")
    parser.add_argument("--elev", type=float, default=None,
                        help="camera elevation, deg above the horizon (default 22)")
    parser.add_argument("--azim", type=float, default=None,
                        help="camera azimuth, deg (matplotlib default -160; MuJoCo default -30)")
    parser.set_defaults(func=run)


def _mujoco_works() -> str | None:
    """None if an offscreen MuJoCo GL context can be made, else the reason."""
    from socdiff_jax.scene import render

    try:
        render.gl_backend()
    except RuntimeError as exc:
        return str(exc)
    return None


def run(args) -> int:
    import pathlib

    from socdiff_jax import cli
    from socdiff_jax.commands.view import expert_trajectory, load_problem_arg
    from socdiff_jax.scene import io, render

    out = pathlib.Path(args.out)
    kind = out.suffix.lower()
    if kind not in (".png", ".gif"):
        raise cli.InputError(f"--out {args.out}: the extension must be .png or .gif")
    if args.trajectory and args.trajectory_pos and args.trajectory != args.trajectory_pos:
        raise cli.InputError(f"{args.trajectory_pos}: give the trajectory once (positional or --trajectory)")
    if args.frames < 1:
        raise cli.InputError(f"--frames: {args.frames} must be >= 1")
    if args.width < 16 or args.height < 16:
        raise cli.InputError(f"--width/--height: {args.width}x{args.height} is too small (>= 16)")
    spec = load_problem_arg(args.problem, args.index)
    traj_path = args.trajectory or args.trajectory_pos
    if traj_path and args.expert:
        raise cli.InputError(f"{traj_path}: give a TRAJECTORY or --expert, not both")
    traj = io.load_trajectory(traj_path) if traj_path else None
    if args.expert:
        traj = expert_trajectory(args.problem, args.index)

    backend = args.backend
    if backend in ("auto", "mujoco"):
        why = _mujoco_works()
        if why is not None:
            if backend == "mujoco" or kind == ".gif":
                print(f"socdiff render: MuJoCo offscreen rendering is unavailable: {why}", file=sys.stderr)
                return cli.EXIT_FAILURE
            print(f"socdiff render: MuJoCo offscreen rendering is unavailable ({why}); using matplotlib",
                  file=sys.stderr)
            backend = "matplotlib"
        else:
            backend = "mujoco"
    if backend == "matplotlib":
        if kind == ".gif":
            raise cli.InputError(f"--out {args.out}: GIF animations need --backend mujoco")
        path = render.render_problem(spec, out, trajectory=traj, elev=22.0 if args.elev is None else args.elev,
                                     azim=-160.0 if args.azim is None else args.azim)
        print(f"wrote {path} (matplotlib)")
        return cli.EXIT_OK

    cam = render.MjCamera()
    cam = render.MjCamera(lookat=cam.lookat, distance=cam.distance,
                          azimuth=cam.azimuth if args.azim is None else args.azim,
                          elevation=cam.elevation if args.elev is None else -args.elev)
    if kind == ".png":
        path = render.render_plan_png(spec, out, traj, ghosts=max(args.ghosts, 0), width=args.width,
                                      height=args.height, camera=cam)
        print(f"wrote {path} (MuJoCo, {args.width}x{args.height})")
        return cli.EXIT_OK
    from tqdm import tqdm

    frames = render.render_plan_frames(spec, traj, args.frames, width=args.width, height=args.height, camera=cam,
                                       progress=lambda it: tqdm(it, total=args.frames, desc="render", unit="frame",
                                                                disable=None))
    path = render.save_animation(frames, out, fps=args.fps)
    print(f"wrote {path} (MuJoCo, {args.frames} frames {args.width}x{args.height}, "
          f"{path.stat().st_size / 1e6:.2f} MB)")
    return cli.EXIT_OK
