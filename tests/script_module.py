"""Load a repository script (experiments/, benchmarks/) as a module for its tests: `load("experiments/x.py")`.

Scripts are not a package, so they are loaded by path; the module is registered in sys.modules under its file
name first, because dataclasses (and pickling) look a class's module up there.
"""
import importlib.util
import pathlib
import sys

REPO = pathlib.Path(__file__).resolve().parents[1]


def load(relpath: str):
    path = REPO / relpath
    spec = importlib.util.spec_from_file_location(path.stem, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[path.stem] = mod
    spec.loader.exec_module(mod)
    return mod
