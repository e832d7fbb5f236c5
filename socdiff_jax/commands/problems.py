"""`socdiff problems generate|show`: make M-pi-nets-style problem sets, or summarise one.

generate writes a problem set (JSON Lines, or HDF5 for .h5/.hdf5), deterministic in
--seed: problem i comes from its own child seed, so the same arguments give the same file.
With --per-scene M (the batch path, many problems per scene for training data) problem i
is number i % M of scene slot i // M, each slot from its own child seed.
"""
from __future__ import annotations

import collections

import numpy as np


def register(parser) -> None:
    sub = parser.add_subparsers(dest="problems_command", metavar="ACTION")
    gen = sub.add_parser("generate", help="generate a problem set")
    from socdiff_jax.scene.types import PROBLEM_TYPES, SCENE_TYPES

    gen.add_argument("--scene", required=True, choices=SCENE_TYPES, help="scene family")
    gen.add_argument("--type", required=True, choices=PROBLEM_TYPES, dest="problem_type", help="problem type")
    gen.add_argument("--n", type=int, required=True, help="number of problems")
    gen.add_argument("--seed", type=int, default=0, help="seed (problem i uses child seed i)")
    gen.add_argument("--start-index", type=int, default=0, help="index of the first problem (for shards)")
    gen.add_argument(
        "--per-scene",
        type=int,
        default=None,
        metavar="M",
        help="batch path: M problems per sampled scene (one batched IK and mesh check per scene); "
        "problem i comes from scene slot i // M",
    )
    gen.add_argument("--out", required=True, help="output file (.jsonl, .json for n = 1, .h5)")
    gen.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    show = sub.add_parser("show", help="summarise a problem or problem set")
    show.add_argument("file", help="problem JSON, problem set JSON Lines or HDF5")
    parser.set_defaults(func=run, _problems_parser=parser)


def run_generate(args) -> int:
    import pathlib

    from socdiff_jax.cli import InputError
    from socdiff_jax.scene import generate, io

    if args.n < 1:
        raise InputError(f"--n: {args.n} must be >= 1")
    out = pathlib.Path(args.out)
    if out.suffix == ".json" and args.n != 1:
        raise InputError(f"--out {out}: a .json file holds one problem; use .jsonl for {args.n}")
    per_scene = getattr(args, "per_scene", None)
    if per_scene is None:
        specs = generate.generate_problems(
            args.scene, args.problem_type, args.n, args.seed, start_index=args.start_index, progress=not args.no_progress
        )
    else:
        if per_scene < 1:
            raise InputError(f"--per-scene: {per_scene} must be >= 1")
        specs = generate.generate_problems_per_scene(
            args.scene,
            args.n,
            args.seed,
            per_scene,
            problem_types=(args.problem_type,),
            start_index=args.start_index,
            progress=not args.no_progress,
        )
    if out.suffix == ".json":
        io.save_problem(specs[0], out)
    else:
        io.save_problem_set(specs, out)
    print(f"wrote {len(specs)} {args.scene}/{args.problem_type} problems to {out}")
    return 0


def _load_any(path):
    import pathlib

    from socdiff_jax.scene import io

    if pathlib.Path(path).suffix == ".json":
        return [io.load_problem(path)]
    return io.load_problem_set(path)


def summary(specs) -> str:
    """A few lines describing a list of problems."""
    lines = [f"{len(specs)} problem(s)"]
    fam = collections.Counter((s.scene_type, s.problem_type) for s in specs)
    for (st, pt), k in sorted(fam.items()):
        lines.append(f"  {st:13s} {pt:14s} {k}")
    nc = np.array([s.num_cuboids for s in specs])
    ny = np.array([s.num_cylinders for s in specs])
    nn = np.array([len(s.negative_volumes) for s in specs])
    lines.append(f"  cuboids per problem: {nc.min()}..{nc.max()} (mean {nc.mean():.1f})")
    lines.append(f"  cylinders per problem: {ny.min()}..{ny.max()} (mean {ny.mean():.1f})")
    lines.append(f"  negative volumes per problem: {nn.min()}..{nn.max()}")
    lines.append(f"  with goal configuration: {sum(s.goal_q is not None for s in specs)}")
    if len(specs) <= 5:
        for i, s in enumerate(specs):
            lines.append(
                f"  [{i}] {s.scene_type}/{s.problem_type} start={np.round(s.start, 3).tolist()} "
                f"goal position={np.round(s.goal_position, 3).tolist()} "
                f"quat_wxyz={np.round(s.goal_quat_wxyz, 3).tolist()}"
            )
    return "\n".join(lines)


def run_show(args) -> int:
    print(f"{args.file}: " + summary(_load_any(args.file)))
    return 0


def run(args) -> int:
    """Dispatch to generate / show (usage error without an action)."""
    if args.problems_command == "generate":
        return run_generate(args)
    if args.problems_command == "show":
        return run_show(args)
    args._problems_parser.print_help()
    return 2
