"""`socdiff render PROBLEM --out scene.png [--trajectory TRAJ]`: draw a problem to PNG."""
from __future__ import annotations


def register(parser) -> None:
    parser.add_argument("problem", help="problem JSON file (socdiff.problem/1), or a .jsonl set with --index")
    parser.add_argument("--out", required=True, help="output PNG")
    parser.add_argument("--trajectory", default=None, help="trajectory JSON (socdiff.trajectory/1) to overlay")
    parser.add_argument("--index", type=int, default=0, help="problem index within a problem set")
    parser.add_argument("--elev", type=float, default=22.0, help="camera elevation (deg)")
    parser.add_argument("--azim", type=float, default=-160.0, help="camera azimuth (deg)")
    parser.set_defaults(func=run)


def run(args) -> int:
    import pathlib

    from socdiff_jax.cli import InputError
    from socdiff_jax.scene import io, render

    if pathlib.Path(args.problem).suffix == ".json":
        spec = io.load_problem(args.problem)
    else:
        specs = io.load_problem_set(args.problem)
        if not 0 <= args.index < len(specs):
            raise InputError(f"{args.problem}: --index {args.index} outside [0, {len(specs)})")
        spec = specs[args.index]
    traj = io.load_trajectory(args.trajectory) if args.trajectory else None
    out = render.render_problem(spec, args.out, trajectory=traj, elev=args.elev, azim=args.azim)
    print(f"wrote {out}")
    return 0
