"""`socdiff bench NAME [ARGS ...]`: run one of the repository's benchmarks (benchmarks/bench_NAME.py).

The benchmarks live beside the package in a source checkout (they save JSON with card, date and
commit under benchmarks/results/); ARGS go to the script unchanged, e.g.
  socdiff bench plan --set data/testsets/v1/global.h5 --out /tmp/plan.json --k 64 --sections latency
  socdiff bench costs --K 500
  socdiff bench check --mjx
"""
from __future__ import annotations

import argparse
import pathlib
import runpy
import sys

BENCH_DIR = pathlib.Path(__file__).resolve().parents[2] / "benchmarks"


def available() -> list[str]:
    """Names of the benchmarks found beside the package (empty outside a source checkout)."""
    return sorted(p.stem[len("bench_"):] for p in BENCH_DIR.glob("bench_*.py"))


def register(parser: argparse.ArgumentParser) -> None:
    names = available()
    parser.description = __doc__
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.add_argument("name", help=f"benchmark: {', '.join(names) or '(none found: not a source checkout)'}")
    parser.add_argument("args", nargs=argparse.REMAINDER, help="arguments for the benchmark (see its --help)")
    parser.set_defaults(func=run)


def run(args) -> int:
    from socdiff_jax import cli

    names = available()
    if args.name not in names:
        raise cli.InputError(f"bench: unknown benchmark {args.name!r}; found {names or 'none'} in {BENCH_DIR}")
    script = BENCH_DIR / f"bench_{args.name}.py"
    argv0, path0 = sys.argv, list(sys.path)
    sys.argv = [str(script)] + list(args.args)
    sys.path.insert(0, str(BENCH_DIR))  # as `python benchmarks/bench_NAME.py` would: its helpers (timing.py) import
    try:
        runpy.run_path(str(script), run_name="__main__")
    except SystemExit as exc:  # the scripts end with sys.exit(main())
        return int(exc.code or 0) if not isinstance(exc.code, str) else 1
    finally:
        sys.argv, sys.path[:] = argv0, path0
    return cli.EXIT_OK
