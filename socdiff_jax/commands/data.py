"""`socdiff data`: expert trajectories (sharded, resumable), merge, data card, test sets."""
from __future__ import annotations

import argparse
import json
import pathlib


def register(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="data_command", metavar="ACTION")
    g = sub.add_parser("generate", help="solve random problems with the global expert into HDF5 shards")
    g.add_argument("--scenes", default="tabletop,cubby,merged_cubby,dresser",
                   help="comma-separated scene types (M-pi-nets' mix among them)")
    g.add_argument("--n", type=int, required=True, help="problems to attempt")
    g.add_argument("--workers", type=int, default=1)
    g.add_argument("--out", required=True, help="output directory (a rerun resumes it)")
    g.add_argument("--seed", type=int, default=0)
    g.add_argument("--shard-size", type=int, default=50)
    g.add_argument("--per-scene", type=int, default=0,
                   help="problems per scene (batch path, much faster; 0 = one scene per problem)")
    g.add_argument("--planner", default="rrtconnect", choices=("rrtconnect", "bitstar"))
    g.add_argument("--time-limit", type=float, default=5.0, help="OMPL budget per problem (s)")
    g.add_argument("--hybrid-expert", default="simple", choices=("simple", "planned"),
                   help="hybrid (local) expert: simple = straight gripper path + DLS IK (the v1 test sets'); "
                        "planned = OMPL plan for the floating gripper + DLS IK with obstacle repulsion "
                        "(solves about twice as many, 3-30x slower per problem)")
    g.add_argument("--no-merge", action="store_true", help="skip writing OUT/merged.h5")
    # Testing hook (kill-and-resume test): sleep after each shard.
    g.add_argument("--shard-delay", type=float, default=0.0, help=argparse.SUPPRESS)
    g.set_defaults(func=run_generate)
    m = sub.add_parser("merge", help="merge the shards of a run into one HDF5 file")
    m.add_argument("--out", required=True)
    m.add_argument("--dest", default=None)
    m.set_defaults(func=run_merge)
    t = sub.add_parser("testsets", help="build the global / both / hybrid test sets")
    t.add_argument("--out", required=True)
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--size", type=int, default=1800, help="problems per test set")
    t.add_argument("--workers", type=int, default=1)
    t.add_argument("--time-limit", type=float, default=15.0, help="OMPL budget per problem (s)")
    t.add_argument("--attempt-factor", type=float, default=1.5,
                   help="problems generated per family = ceil(wanted x factor); a shortfall is reported")
    t.add_argument("--hybrid-expert", default="simple", choices=("simple", "planned"),
                   help="hybrid expert deciding the hybrid and both sets: simple built v1; planned fills "
                        "more of them in cubbies and drawers (same problems for the same seed)")
    t.add_argument("--solutions", default="inline", choices=("inline", "archive"),
                   help="expert solutions inside each set file as float32 (v1) or beside it as a compact archive "
                        "(1e-3 rad steps, about a tenth of the size)")
    t.add_argument("--scenes", default=None, help=argparse.SUPPRESS)  # tests: e.g. "toy"
    t.set_defaults(func=run_testsets)
    v = sub.add_parser("verify", help="mesh-check every stored trajectory against its own stored obstacles")
    v.add_argument("path", help="a `data generate` folder (every shard) or one HDF5 file in the shard layout")
    v.add_argument("--resolution", type=float, default=0.05, help="interpolation between waypoints (rad)")
    v.add_argument("--clean", default=None,
                   help="one HDF5 file in: write a copy here with the failing solutions' success flags cleared")
    v.add_argument("--report", default=None, help="write the full JSON report here")
    v.set_defaults(func=run_verify)
    parser.set_defaults(func=lambda args: (parser.print_help(), 2)[1])


def run_generate(args) -> int:
    from socdiff_jax.cli import InputError
    from socdiff_jax.data import generate as gen
    from socdiff_jax.data.global_expert import GlobalExpertConfig

    scenes = tuple(s.strip() for s in args.scenes.split(",") if s.strip())
    bad = [s for s in scenes if s not in gen.SCENE_TYPES + ("toy",)]
    if bad:
        raise InputError(f"option --scenes: unknown scene type(s) {bad}; expected {gen.SCENE_TYPES}")
    if args.n <= 0 or args.shard_size <= 0 or args.workers <= 0 or args.per_scene < 0:
        raise InputError("options --n, --shard-size, --workers: must be positive; --per-scene >= 0")
    cfg = gen.GenerationConfig(
        scenes=scenes, n=args.n, seed=args.seed, shard_size=args.shard_size,
        expert=GlobalExpertConfig(planner=args.planner, time_limit=args.time_limit),
        per_scene=args.per_scene, hybrid_expert=args.hybrid_expert,
    )
    try:
        card = gen.generate(cfg, args.out, workers=args.workers, shard_delay=args.shard_delay)
    except ValueError as exc:
        raise InputError(str(exc)) from exc
    if not args.no_merge:
        gen.merge(args.out)
    print(json.dumps({k: card[k] for k in ("attempted", "global_solved", "global_solve_rate",
                                           "failure_reasons", "trajectories_per_s_per_core")}))
    return 0


def run_merge(args) -> int:
    from socdiff_jax.cli import InputError
    from socdiff_jax.data import generate as gen

    if not (pathlib.Path(args.out) / "shards").is_dir():
        raise InputError(f"directory {args.out}: no 'shards' folder")
    print(gen.merge(args.out, args.dest))
    return 0


def run_testsets(args) -> int:
    from socdiff_jax.data import testsets

    mix = None if args.scenes is None else {s: 1 for s in args.scenes.split(",")}
    result = testsets.build_testsets(args.out, seed=args.seed, size=args.size, workers=args.workers,
                                     time_limit=args.time_limit, mix=mix,
                                     attempt_factor=args.attempt_factor, hybrid_expert=args.hybrid_expert,
                                     solutions=args.solutions)
    print(json.dumps(result))
    return 0


def run_verify(args) -> int:
    """Exit 0 if every stored solution passes, 1 if any fails (listed in the report)."""
    from socdiff_jax.cli import InputError
    from socdiff_jax.data import verify

    path = pathlib.Path(args.path)
    if not path.exists():
        raise InputError(f"path {path}: does not exist")
    if args.resolution <= 0:
        raise InputError("option --resolution: must be positive")
    if args.clean and not path.is_file():
        raise InputError("option --clean: needs one HDF5 file (merge a folder first with `socdiff data merge`)")
    reports = verify.verify_run(path, resolution_rad=args.resolution, progress=True)
    bad = [r for r in reports if not r.ok]
    out = {
        "files": len(reports),
        "global_checked": sum(r.global_checked for r in reports),
        "hybrid_checked": sum(r.hybrid_checked for r in reports),
        "global_failed": sum(len(r.bad_global) for r in reports),
        "hybrid_failed": sum(len(r.bad_hybrid) for r in reports),
        "files_with_failures": [r.path for r in bad],
    }
    if args.report:
        from socdiff_jax.provenance import provenance
        from socdiff_jax.scene.io import atomic_write

        full = {**out, "resolution_rad": args.resolution, **provenance(), "reports": [r.to_json() for r in reports]}
        atomic_write(args.report, lambda fh: json.dump(full, fh, indent=1))
    if args.clean:
        out["clean"] = str(verify.write_clean(path, args.clean, reports[0]))
    print(json.dumps(out))
    return 1 if bad else 0
