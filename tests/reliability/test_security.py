"""Security: no eval/exec/unrestricted unpickling anywhere; hostile pickles run nothing; outputs stay put.

- A source scan (ast, not grep: comments and strings do not count) of socdiff_jax/, experiments/,
  benchmarks/ and examples/ for eval, exec, compile, __import__ of data, pickle.load(s),
  pickle.Unpickler outside scene/mpinets_import.RestrictedUnpickler, np.load(allow_pickle=True),
  torch.load, yaml.load, marshal, shelve, os.system and shell=True.
- Hand-written hostile pickles (protocol 0 opcodes, so no class of ours is needed) aimed at
  os.system, subprocess, builtins.eval / getattr, numpy.load, copyreg._reconstructor: each is
  refused with InputError and its marker file never appears (tests/test_mpinets_import.py has
  the __reduce__-class and builtins.eval cases).
- Problem files with path-like fields ("out", "name": "../../x", absolute paths): planning,
  checking and evaluating them writes only inside the chosen output folder.
"""
from __future__ import annotations

import ast
import json
import os
import pathlib

import numpy as np
import pytest

from socdiff_jax import cli

from .conftest import REPO, run_cli, write_json

SCANNED = ("socdiff_jax", "experiments", "benchmarks", "examples")
RESTRICTED_UNPICKLER = pathlib.Path("socdiff_jax/scene/mpinets_import.py")
#: Modules whose import_module calls take names from a constant table in the same file (checked below).
FIXED_IMPORT_TABLES = {pathlib.Path("socdiff_jax/cli.py"), pathlib.Path("socdiff_jax/__init__.py")}


def _py_files():
    for top in SCANNED:
        root = REPO / top
        if root.is_dir():
            yield from sorted(root.rglob("*.py"))


def _dotted(node) -> str:
    if isinstance(node, ast.Name):
        return node.id
    if isinstance(node, ast.Attribute):
        return f"{_dotted(node.value)}.{node.attr}"
    return ""


def _findings(path: pathlib.Path, root: pathlib.Path = REPO) -> list[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    rel = path.relative_to(root)
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ClassDef) and any(_dotted(b).endswith("Unpickler") for b in node.bases) and \
                not (rel == RESTRICTED_UNPICKLER and node.name == "RestrictedUnpickler"):
            out.append(f"{rel}:{node.lineno}: Unpickler subclass {node.name}")
        if not isinstance(node, ast.Call):
            continue
        name = _dotted(node.func)
        kw = {k.arg: k.value for k in node.keywords}
        bad = None
        if name in ("eval", "exec", "compile", "builtins.eval", "builtins.exec"):
            bad = name
        elif name in ("__import__", "importlib.import_module") and not all(
                isinstance(a, ast.Constant) for a in node.args):
            # the CLI and the package's lazy exports import from their own fixed module tables
            if rel not in FIXED_IMPORT_TABLES:
                bad = name
        elif name.split(".")[-1] in ("load", "loads") and name.split(".")[0] in (  # noqa: SIM114 - one finding per pattern
                "pickle", "cPickle", "dill", "cloudpickle", "joblib"):
            bad = name
        elif name.endswith("Unpickler") and rel != RESTRICTED_UNPICKLER:
            bad = name
        elif name in ("np.load", "numpy.load") and isinstance(kw.get("allow_pickle"), ast.Constant) and \
                kw["allow_pickle"].value:
            bad = "np.load(allow_pickle=True)"
        elif name in ("torch.load", "yaml.load", "marshal.load", "marshal.loads", "shelve.open", "os.system",
                      "os.popen"):
            bad = name
        elif isinstance(kw.get("shell"), ast.Constant) and kw["shell"].value:
            bad = f"{name}(shell=True)"
        if bad:
            out.append(f"{rel}:{node.lineno}: {bad}")
    return out


def test_no_eval_exec_or_unrestricted_unpickling_in_the_source():
    files = list(_py_files())
    assert len(files) > 30  # the scan really saw the package
    found = [f for p in files for f in _findings(p)]
    assert not found, "\n".join(found)


def test_dynamic_imports_come_from_constant_tables():
    """cli.COMMANDS and socdiff_jax._EXPORTS name only socdiff_jax modules (no input reaches import_module)."""
    import socdiff_jax
    from socdiff_jax import cli as cli_mod

    mods = [m for _, m, _ in cli_mod.COMMANDS] + list(socdiff_jax._EXPORTS.values())
    assert mods and all(m.startswith("socdiff_jax.") for m in mods), mods


def test_the_scan_can_fail(tmp_path):
    """The scanner flags each pattern it claims to (a scan that finds nothing proves nothing)."""
    src = tmp_path / "bad.py"
    src.write_text("import pickle, numpy as np, os, subprocess\n"
                   "eval(x)\nexec(y)\npickle.loads(b)\nnp.load(f, allow_pickle=True)\nos.system(c)\n"
                   "subprocess.run(c, shell=True)\nclass U(pickle.Unpickler):\n    pass\n# eval(in a comment)\n")
    found = _findings(src, tmp_path)
    kinds = " ".join(found)
    for k in ("eval", "exec", "pickle.loads", "allow_pickle", "os.system", "shell=True", "Unpickler subclass U"):
        assert k in kinds, (k, found)
    assert len(found) == 7


# ----------------------------------------------------------------------------- hostile pickles


def _hostile(marker: pathlib.Path) -> dict:
    m = str(marker)
    return {
        "os_system": f"cos\nsystem\n(S'touch {m}'\ntR.".encode(),
        "posix_system": f"cposix\nsystem\n(S'touch {m}'\ntR.".encode(),
        "subprocess": f"csubprocess\ncall\n((S'touch'\nS'{m}'\nltR.".encode(),
        "builtins_exec": f"cbuiltins\nexec\n(S'open(\"{m}\", \"w\")'\ntR.".encode(),
        "py2_builtin_eval": f"c__builtin__\neval\n(S'open(\"{m}\", \"w\")'\ntR.".encode(),
        "getattr": b"cbuiltins\ngetattr\n(cbuiltins\nopen\nS'mode'\ntR.",
        "numpy_load": f"cnumpy\nload\n(S'{m}'\ntR.".encode(),
        # copyreg._reconstructor is allowed, but only for our inert stand-ins over object
        "reconstructor_os": f"ccopy_reg\n_reconstructor\n(cos\nsystem\ncbuiltins\nobject\nS'touch {m}'\ntR.".encode(),
        "reconstructor_dict": b"ccopy_reg\n_reconstructor\n(cmpinets.types\nPlanningProblem\nc__builtin__\ndict\nNtR.",
        "codecs_then_exec": f"c_codecs\nencode\n(S'x'\nS'latin1'\ntRcbuiltins\nexec\n(S'open(\"{m}\", \"w\")'\ntR.".encode(),
        "truncated": b"(dp0\nS'cubby'\np1\n(dp2",
        "garbage": np.random.default_rng(0).bytes(64),
        # corrupt length fields: BINBYTES8 past sys.maxsize (OverflowError), BYTEARRAY8 of 2^63 - 1 bytes
        "huge_binbytes8": b"\x80\x05\x8e" + (2**64 - 2).to_bytes(8, "little") + b"x.",
        "huge_bytearray8": b"\x80\x05\x96" + (2**62).to_bytes(8, "little") + b"x.",
    }


@pytest.mark.parametrize("name", sorted(_hostile(pathlib.Path("m"))))
def test_hostile_pickle_is_refused_and_runs_nothing(tmp_path, name):
    from socdiff_jax.scene import mpinets_import

    marker = tmp_path / "PWNED"
    f = tmp_path / f"{name}.pkl"
    f.write_bytes(_hostile(marker)[name])
    with pytest.raises(cli.InputError, match=str(f)):
        mpinets_import.load_mpinets_pickle(f)
    assert not marker.exists()


def test_random_bytes_are_refused_with_an_input_error(tmp_path):
    """Seeded fuzz: no byte string makes the loader raise anything but InputError (naming the file).
    Before the fix about 1.8% of random 64-byte strings raised MemoryError or OverflowError."""
    from socdiff_jax.scene import mpinets_import

    rng = np.random.default_rng(1)
    f = tmp_path / "fuzz.pkl"
    for _ in range(3000):
        f.write_bytes(rng.bytes(64))
        with pytest.raises(cli.InputError, match=str(f)):
            mpinets_import.load_mpinets_pickle(f)


# ----------------------------------------------------------------------------- outputs stay in the output folder

EVIL_EXTRA = {
    "out": "/tmp/socdiff_evil_out.json",
    "name": "../../socdiff_evil_name",
    "trajectory": "../evil_trajectory.json",
    "path": "/etc/socdiff_evil",
    "results": "../../results_0000.jsonl",
}


def _tree(root: pathlib.Path) -> set:
    return {p.relative_to(root) for p in root.rglob("*")}


def _no_evil_files(root):
    for v in EVIL_EXTRA.values():
        for base in (root, root / "a", root / "a" / "b"):
            assert not (base / v).resolve().exists() or (base / v).resolve() == root.resolve(), v
    assert not pathlib.Path("/tmp/socdiff_evil_out.json").exists()


def test_path_fields_in_a_problem_are_never_written_to(tmp_path, problem_dict, tiny_model_dir, monkeypatch):
    from socdiff_jax import planner

    problem_dict.update(EVIL_EXTRA)
    work = tmp_path / "a" / "b"
    work.mkdir(parents=True)
    f = write_json(work / "p.json", problem_dict)
    out_dir = work / "out"

    def line_plan(self, spec, key):  # the writer is under test, not the chain
        w = np.linspace(spec.start, spec.goal_q, 8)
        return planner.PlanResult(trajectory=w, index=0, costs=np.zeros(4), start_step=0, u_curve=np.zeros(8),
                                  u_ema_curve=np.zeros(8), success=True, num_checked=1, goal_q=spec.goal_q,
                                  goal_from_ik=False, ik_ok=True, timings={"total": 0.0}, message="line")

    monkeypatch.setattr(planner.Planner, "plan", line_plan)
    monkeypatch.chdir(work)
    before = _tree(tmp_path)
    rc, _, e = run_cli(["plan", f, "--out", out_dir / "plan.json", "--model", tiny_model_dir, "--k", 4])
    assert rc == 0, e
    rc, _, e = run_cli(["check", f, out_dir / "plan.json"])
    assert rc == 0, e
    new = _tree(tmp_path) - before
    assert new == {pathlib.Path("a/b/out"), pathlib.Path("a/b/out/plan.json")}, new
    written = json.loads((out_dir / "plan.json").read_text())
    assert written["problem"] == str(f)  # the input's own path, as metadata only
    _no_evil_files(tmp_path)


def test_evaluate_writes_only_into_its_out_folder(tmp_path, monkeypatch):
    from socdiff_jax import evaluate as ev
    from socdiff_jax.scene import io

    from . import _jobs

    specs = [s.replace(extra=dict(EVIL_EXTRA)) for s in _jobs.eval_specs(2)]
    work = tmp_path / "a" / "b"
    work.mkdir(parents=True)
    io.save_problem_set(specs, work / "set.jsonl")
    monkeypatch.chdir(work)
    before = _tree(tmp_path)
    loaded = io.load_problem_set(work / "set.jsonl")
    assert loaded[0].extra["name"] == EVIL_EXTRA["name"]  # kept as data ...
    ev.evaluate(loaded, _jobs.KeyedFakePlanner(), __import__("jax").random.PRNGKey(0), work / "ev", chunk=1,
                progress=False, save_trajectories=True)
    new = _tree(tmp_path) - before
    assert new and all(str(p).startswith("a/b/ev") for p in new), new  # ... never used as a path
    _no_evil_files(tmp_path)


def test_default_evaluate_folder_stays_under_runs_evaluate(tmp_path, monkeypatch):
    import argparse

    from socdiff_jax.commands import evaluate as cmd

    parser = argparse.ArgumentParser()
    cmd.register(parser)
    captured = {}

    def fake_evaluate(problems, planner, key, out, **kw):
        captured["out"] = pathlib.Path(out)
        raise cli.InputError("stop here")

    from socdiff_jax import evaluate as ev
    from socdiff_jax import planner

    from . import _jobs

    monkeypatch.chdir(tmp_path)
    from socdiff_jax.scene import io

    io.save_problem_set(_jobs.eval_specs(1), tmp_path / "...jsonl")
    monkeypatch.setattr(ev, "evaluate", fake_evaluate)
    monkeypatch.setattr(planner, "Planner", lambda **kw: type("P", (), {"schedule": type("S", (), {"T": 8})()})())
    args = parser.parse_args(["--set", str(tmp_path / "...jsonl")])
    with pytest.raises(cli.InputError):
        cmd.run(args)
    out = (tmp_path / captured["out"]).resolve()
    assert out.is_relative_to((tmp_path / "runs" / "evaluate").resolve()) and out != (tmp_path / "runs" / "evaluate").resolve(), out
