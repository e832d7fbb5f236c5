"""`socdiff`: one entry point, one subcommand per pipeline stage.

Each subcommand lives in `socdiff_jax/commands/<name>.py`, which defines
`register(subparsers)`; the module is imported only when listed here, so a stage's
heavy imports (jax, mujoco, ompl) cost nothing to the others.
"""
from __future__ import annotations

import argparse
import importlib
import sys

#: (subcommand, module, one-line help), in pipeline order.
COMMANDS = (
    ("problems", "socdiff_jax.commands.problems", "generate and inspect planning problems"),
    ("render", "socdiff_jax.commands.render", "draw a problem (and a trajectory) to PNG or an animated GIF"),
    ("check", "socdiff_jax.commands.check", "mesh-check a trajectory against a problem"),
    ("data", "socdiff_jax.commands.data", "generate expert trajectories and test sets"),
    ("train", "socdiff_jax.commands.train", "train the diffusion model"),
    ("plan", "socdiff_jax.commands.plan", "plan a problem with the guided diffusion planner"),
    ("evaluate", "socdiff_jax.commands.evaluate", "evaluate the planner on a test set"),
    ("bench", "socdiff_jax.commands.bench", "run a benchmark (planner latency and throughput, costs, checks, training)"),
    ("view", "socdiff_jax.commands.view", "web viewer of a problem and its plan"),
)

#: Documented exit codes.
EXIT_OK = 0
EXIT_FAILURE = 1  # the job ran but its result is negative (e.g. no collision-free plan)
EXIT_USAGE = 2  # bad command line
EXIT_BAD_INPUT = 3  # an input file is missing or malformed
EXIT_NUMERICAL = 4  # a numerical failure (NaN) was detected


class InputError(Exception):
    """A user input is malformed; the message names the file and the field."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="socdiff",
        description="Sum-of-Costs Diffusion with Dynamic Guidance: Panda motion planning in JAX.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, module, help_text in COMMANDS:
        try:
            mod = importlib.import_module(module)
        except ModuleNotFoundError as exc:
            if exc.name == module:
                continue  # stage not built yet
            raise
        mod.register(sub.add_parser(name, help=help_text, description=help_text))
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return EXIT_USAGE
    try:
        return int(args.func(args) or 0)
    except InputError as exc:
        print(f"socdiff {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print(f"socdiff {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    # Re-import under the package name, so that `InputError` raised by the stages (imported
    # from `socdiff_jax.cli`) is the class `main` catches, not a twin in `__main__`.
    from socdiff_jax.cli import main as _main

    sys.exit(_main())
