"""`socdiff check PROBLEM TRAJECTORY`: mesh-check a trajectory against a problem.

Prints the `check_problem` JSON report to stdout. Exit status: 0 whenever the check ran
(read success_paper / success_mpinets in the report), 3 for a malformed input file or a
check that would interpolate more than MAX_CONFIGS configurations (a tiny --resolution, or
waypoints thousands of radians apart).
"""
from __future__ import annotations

import json

#: Most configurations one check may interpolate (about a minute of MuJoCo on one core).
MAX_CONFIGS = 2_000_000


def num_configs(waypoints, resolution: float) -> float:
    """Configurations `mesh.interpolate` would make for waypoints (H, 7), in float (no overflow)."""
    import numpy as np

    steps = np.max(np.abs(np.diff(np.asarray(waypoints, np.float64), axis=0)), axis=1, initial=0.0)
    return 1.0 + float(np.sum(np.maximum(1.0, np.ceil(steps / resolution))))


def register(parser) -> None:
    parser.add_argument("problem", help="problem JSON file (socdiff problem format)")
    parser.add_argument("trajectory", help="trajectory JSON file (socdiff.trajectory/1)")
    parser.add_argument("--resolution", type=float, default=None,
                        help="max joint step (rad) between checked configurations (default 0.05)")
    parser.add_argument("--simplified", action="store_true", help="use the simplified (MJX) hulls")
    parser.set_defaults(func=run)


def run(args) -> int:
    from socdiff_jax import cli
    from socdiff_jax.check import mesh, report
    from socdiff_jax.scene import io  # lazy: heavy imports only for this subcommand

    spec = io.load_problem(args.problem)
    waypoints = io.load_trajectory(args.trajectory)
    resolution = mesh.DEFAULT_RESOLUTION_RAD if args.resolution is None else args.resolution
    if not (resolution > 0 and resolution < float("inf")):
        raise cli.InputError(f"--resolution: {resolution} must be finite and > 0")
    n = num_configs(waypoints, resolution)
    if n > MAX_CONFIGS:
        raise cli.InputError(f"{args.trajectory}: field 'waypoints': at --resolution {resolution} the check would "
                             f"interpolate {n:.3g} configurations (max {MAX_CONFIGS:,}); waypoints too far apart "
                             "or the resolution too fine")
    fields = report.problem_fields(spec)
    checker = mesh.MeshChecker(fields["scene"], simplified=args.simplified)
    out = report.check_problem_arrays(waypoints, resolution_rad=resolution, checker=checker, **fields)
    out["problem"] = str(args.problem)
    out["trajectory"] = str(args.trajectory)
    print(json.dumps(out, indent=2))
    return 0
