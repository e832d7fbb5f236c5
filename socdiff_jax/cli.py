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


#: Commands whose GPU results can depend on the order of floating-point reductions.
DETERMINISTIC_COMMANDS = ("plan", "evaluate", "train")
DETERMINISTIC_FLAG = "--xla_gpu_deterministic_ops=true"
DETERMINISTIC_HELP = (f"GPU: ask XLA for deterministic reductions ({DETERMINISTIC_FLAG} in XLA_FLAGS) so the same "
                      "key gives the same plan bit for bit (on the CPU runs are deterministic anyway; its cost on "
                      "the GPU is not measured yet)")


def enable_deterministic() -> None:
    """Add XLA's deterministic-ops flag to XLA_FLAGS; effective only before JAX starts its backend."""
    import os

    flags = os.environ.get("XLA_FLAGS", "")
    if DETERMINISTIC_FLAG.split("=")[0] not in flags:
        os.environ["XLA_FLAGS"] = (flags + " " + DETERMINISTIC_FLAG).strip()


CONFIG_HELP = ("JSON file of this command's options ({\"k\": 64, \"steps\": 2500, ...}; names as the long "
               "flags with - written _); flags given on the command line override it")


def build_parser(subparsers: dict | None = None) -> argparse.ArgumentParser:
    """The socdiff parser; `subparsers` (if given) is filled with name -> subcommand parser."""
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
        sp = sub.add_parser(name, help=help_text, description=help_text)
        mod.register(sp)
        if name != "bench":  # bench hands every argument to the benchmark script
            sp.add_argument("--config", default=None, metavar="FILE.json", help=CONFIG_HELP)
        if name in DETERMINISTIC_COMMANDS:
            sp.add_argument("--deterministic", action="store_true", help=DETERMINISTIC_HELP)
        if subparsers is not None:
            subparsers[name] = sp
    return parser


def _apply_config(sp: argparse.ArgumentParser, path: str) -> None:
    """Set the subcommand's defaults from a JSON file; unknown names and bad files are InputError."""
    import pathlib

    from socdiff_jax.scene import io

    p = pathlib.Path(path)
    try:
        cfg = io.read_json(p)  # the problem files' reader: missing, folder, not UTF-8, not JSON, too deep
    except InputError as exc:
        raise InputError(f"--config {exc}") from None
    if not isinstance(cfg, dict):
        raise InputError(f"--config {p}: expected a JSON object of option names, got {type(cfg).__name__}")
    actions = {a.dest: a for a in sp._actions if a.option_strings and a.dest not in ("help", "config")}
    unknown = sorted(set(cfg) - set(actions))
    if unknown:
        raise InputError(f"--config {p}: unknown option(s) {unknown}; known: {sorted(actions)}")
    for k, v in cfg.items():
        a = actions[k]
        if a.type is not None and isinstance(v, str):  # a string is parsed as the flag would parse it
            try:
                v = a.type(v)
            except (TypeError, ValueError, argparse.ArgumentTypeError) as exc:
                raise InputError(f"--config {p}: field '{k}': {exc}") from None
            cfg[k] = v
        if a.choices is not None and v not in a.choices:
            raise InputError(f"--config {p}: field '{k}': {v!r} is not one of {list(a.choices)}")
        a.required = False  # a required flag may come from the file
    sp.set_defaults(**cfg)


def _config_arg(argv: list, commands: dict) -> tuple[str | None, str | None]:
    """(subcommand, --config value) found in argv before parsing (so a file can fill required flags)."""
    cmd = next((a for a in argv if a in commands), None)
    for i, a in enumerate(argv):
        if a == "--config" and i + 1 < len(argv):
            return cmd, argv[i + 1]
        if a.startswith("--config="):
            return cmd, a.split("=", 1)[1]
    return cmd, None


def main(argv=None) -> int:
    subparsers: dict = {}
    parser = build_parser(subparsers)
    argv = list(sys.argv[1:] if argv is None else argv)
    cmd, config = _config_arg(argv, subparsers)
    if cmd is not None and config is not None and cmd != "bench":
        try:
            _apply_config(subparsers[cmd], config)
        except InputError as exc:
            print(f"socdiff {cmd}: error: {exc}", file=sys.stderr)
            return EXIT_BAD_INPUT
    args = parser.parse_args(argv)
    if getattr(args, "deterministic", False):
        enable_deterministic()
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
