"""kill -9 during training and evaluation, then resume: nothing lost, result == uninterrupted run.

Each job (tests/reliability/_jobs.py) runs in a subprocess that sleeps between steps so a
SIGKILL lands mid-run; the test kills it as soon as its first durable output appears (an orbax
checkpoint, a chunk file), resumes in this process and compares with an uninterrupted run.
Data generation's kill -9 test is tests/test_data_generate.py::test_kill_and_resume_matches_uninterrupted;
here its torn-shard case. Every writer's atomicity is audited by source scan at the end.
"""
from __future__ import annotations

import json
import os
import pathlib
import re
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from . import _jobs
from .conftest import REPO, run_cli

TESTS = pathlib.Path(__file__).resolve().parents[1]


def _spawn(job, out, delay):
    env = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONPATH=f"{TESTS}{os.pathsep}{os.environ.get('PYTHONPATH', '')}")
    return subprocess.Popen([sys.executable, "-m", "reliability._jobs", job, str(out), str(delay)], env=env,
                            cwd=str(TESTS), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)


def _kill_when(proc, ready, timeout=240.0):
    """SIGKILL proc's process group as soon as ready() is true; returns whether it was still running."""
    deadline = time.time() + timeout
    while not ready() and time.time() < deadline and proc.poll() is None:
        time.sleep(0.05)
    alive = proc.poll() is None
    if alive:
        os.killpg(proc.pid, signal.SIGKILL)
    err = proc.communicate()[1].decode(errors="replace")
    assert ready(), f"job never reached its first durable output:\n{err[-3000:]}"
    return alive


# ----------------------------------------------------------------------------- training


@pytest.fixture(scope="module")
def train_reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("train_ref")
    summary = _jobs.run_train(out)
    return out, summary


@pytest.fixture(scope="module")
def killed_train_run(tmp_path_factory):
    """A run dir whose training job got SIGKILL right after its first checkpoint (step 10)."""
    out = tmp_path_factory.mktemp("train_killed")
    proc = _spawn("train", out, 0.25)
    assert _kill_when(proc, lambda: (out / "checkpoints" / "10").is_dir())
    steps = sorted(int(p.name) for p in (out / "checkpoints").iterdir() if p.name.isdigit())
    assert steps and max(steps) < _jobs.train_cfg().steps, steps  # killed mid-run
    assert not (out / "model").exists()  # the export is written at a clean stop only
    return out


def _metrics(out):
    return [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines() if line.strip()]


def _same_params(a_dir, b_dir):
    import jax

    from socdiff_jax import checkpoint

    pa, pb = checkpoint.load_model(a_dir).params, checkpoint.load_model(b_dir).params
    jax.tree_util.tree_map(np.testing.assert_array_equal, pa, pb)


def _copy(src, dst):
    shutil.copytree(src, dst)
    return dst


@pytest.mark.slow  # two compiles of the train step (~25 s each on 2 loaded cores)
def test_train_kill9_then_resume_equals_uninterrupted(train_reference, killed_train_run, tmp_path):
    ref_out, ref = train_reference
    out = _copy(killed_train_run, tmp_path / "run")
    s = _jobs.run_train(out)
    assert s.resumed_from >= 10 and s.steps == ref.steps and not s.stopped_early
    got, want = _metrics(out), _metrics(ref_out)
    assert [r["step"] for r in got] == [r["step"] for r in want]
    for a, b in zip(got, want):
        assert (a["loss"], a["grad_norm"], a["lr"]) == (b["loss"], b["grad_norm"], b["lr"]), (a, b)
    _same_params(out / "model", ref_out / "model")  # bit for bit


@pytest.mark.slow  # two compiles of the train step (~25 s each on 2 loaded cores)
def test_killed_run_dir_loads_its_latest_checkpoint(killed_train_run):
    """A killed run is still a model directory: load_model takes the newest finished checkpoint."""
    from socdiff_jax import checkpoint

    m = checkpoint.load_model(killed_train_run)
    assert m.meta["step"] >= 10 and m.model_cfg == _jobs.train_cfg().model


def _tear_latest_checkpoint(out):
    ck = out / "checkpoints"
    latest = max((p for p in ck.iterdir() if p.name.isdigit()), key=lambda p: int(p.name))
    files = sorted((f for f in latest.rglob("*") if f.is_file()), key=lambda f: f.stat().st_size)
    for f in files[-3:]:  # the biggest files hold the arrays
        f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])
    return latest


@pytest.mark.slow  # two compiles of the train step (~25 s each on 2 loaded cores)
def test_torn_checkpoint_is_a_clear_error_for_load_model(killed_train_run, tmp_path):
    from socdiff_jax import checkpoint

    out = _copy(killed_train_run, tmp_path / "run")
    _tear_latest_checkpoint(out)
    with pytest.raises(checkpoint.CheckpointError, match="checkpoints"):
        checkpoint.load_model(out)


@pytest.mark.slow
def test_train_resume_over_a_torn_checkpoint(train_reference, killed_train_run, tmp_path):
    """The newest of two checkpoints torn (disk full, a foreign writer): resume from the older one,
    and the finished run still equals the uninterrupted one bit for bit."""
    ref_out, _ = train_reference
    out = _copy(killed_train_run, tmp_path / "run")
    _jobs.run_train(out, stop_at_step=20)  # checkpoints 10 and 20
    _tear_latest_checkpoint(out)
    s = _jobs.run_train(out)
    assert s.resumed_from == 10 and not s.stopped_early
    _same_params(out / "model", ref_out / "model")


@pytest.mark.slow
def test_train_resume_after_a_torn_metrics_line(train_reference, killed_train_run, tmp_path):
    """SIGKILL inside the metrics append leaves half a JSON line; the resume must not choke on it."""
    ref_out, _ = train_reference
    out = _copy(killed_train_run, tmp_path / "run")
    with open(out / "metrics.jsonl", "a") as f:
        f.write('{"step": 99, "loss": 0.12')  # torn
    _jobs.run_train(out)
    _same_params(out / "model", ref_out / "model")


def test_torn_orbax_checkpoint_is_a_clear_error(tmp_path):
    """A training-run layout (config.json + orbax checkpoints/<step>) torn on disk -> CheckpointError."""
    import orbax.checkpoint as ocp

    from socdiff_jax import checkpoint

    from .conftest import tiny_model

    m = tiny_model()
    checkpoint.write_config(tmp_path / "config.json", m.model_cfg, m.diffusion_cfg, {"normalised": True},
                            train={"ema_decay": 0.9})
    state = {"step": np.int32(5), "params": m.params, "ema_params": m.params}
    with ocp.CheckpointManager((tmp_path / "checkpoints").absolute(), options=ocp.CheckpointManagerOptions(
            create=True, enable_async_checkpointing=False)) as mngr:
        mngr.save(5, args=ocp.args.StandardSave(state))
    loaded = checkpoint.load_model(tmp_path)  # whole: loads
    assert loaded.meta["step"] == 5
    _tear_latest_checkpoint(tmp_path)
    with pytest.raises(checkpoint.CheckpointError, match="checkpoints"):
        checkpoint.load_model(tmp_path)


# ----------------------------------------------------------------------------- evaluation


def _comparable(records):
    """Records without the fields that measure time (they differ between any two runs)."""
    drop = {"timings", "plan_time_s", "wall_s", "compiled"}
    return [{k: v for k, v in r.items() if k not in drop} for r in records]


@pytest.fixture(scope="module")
def eval_reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("eval_ref")
    return out, _jobs.run_evaluate(out)


def test_evaluate_kill9_then_resume_equals_uninterrupted(eval_reference, tmp_path):
    from socdiff_jax import evaluate as ev

    ref_out, ref = eval_reference
    out = tmp_path / "ev"
    proc = _spawn("evaluate", out, 1.0)
    assert _kill_when(proc, lambda: ev.chunk_path(out, 1).is_file())
    done = sorted(out.glob("results_*.jsonl"))
    assert 2 <= len(done) < 6 and not (out / "summary.json").exists(), done  # killed mid-run
    before = {p.name: p.read_bytes() for p in done}
    planner = _jobs.KeyedFakePlanner()
    s = _jobs.run_evaluate(out, planner=planner)
    assert planner.calls == 6 - len(done)  # only the chunks the kill cut off are planned again
    assert all((out / n).read_bytes() == b for n, b in before.items())  # finished chunks untouched
    assert not list(out.glob(".results_*"))  # no temporary left behind
    assert s["complete"] and s["problems_done"] == ref["problems_done"] == 6
    assert _comparable(ev.read_results(out)) == _comparable(ev.read_results(ref_out))
    for k in ("by_scene_type", "by_problem_type"):
        assert s[k].keys() == ref[k].keys()
    strip = lambda d: {k: v for k, v in d.items() if "time" not in k}
    assert strip(s["overall"]) == strip(ref["overall"])


@pytest.mark.slow  # three compiles of the real tiny chain (~30 s each on 2 loaded cores)
def test_evaluate_cli_kill9_with_the_real_planner(tmp_path, tiny_model_dir):
    """`socdiff evaluate` with the real planner and a tiny model: kill -9 after chunk 0, rerun, compare."""
    from socdiff_jax import evaluate as ev
    from socdiff_jax.scene import io

    specs = _jobs.eval_specs(3)
    pset = tmp_path / "set.jsonl"
    io.save_problem_set(specs, pset)
    args = ["evaluate", "--set", str(pset), "--model", str(tiny_model_dir), "--k", "4", "--chunk", "1",
            "--goal-q", "--no-progress", "--seed", "3"]
    ref_out, out = tmp_path / "ref", tmp_path / "run"
    assert run_cli(args + ["--out", ref_out])[0] == 0
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    proc = subprocess.Popen([sys.executable, "-m", "socdiff_jax.cli", *args, "--out", str(out)], env=env,
                            cwd=str(REPO), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
    alive = _kill_when(proc, lambda: ev.chunk_path(out, 0).is_file(), timeout=400)
    assert run_cli(args + ["--out", out])[0] == 0
    assert _comparable(ev.read_results(out)) == _comparable(ev.read_results(ref_out)), alive


# ----------------------------------------------------------------------------- data generation


def test_torn_shard_is_regenerated_and_merge_equals_uninterrupted(tmp_path):
    """A shard torn after the fact (disk, copy, a foreign writer) is not trusted: the rerun redoes it."""
    import h5py

    from socdiff_jax.data import generate as gen
    from socdiff_jax.data.global_expert import GlobalExpertConfig

    cfg = gen.GenerationConfig(scenes=("toy",), n=4, seed=5, shard_size=2, expert=GlobalExpertConfig(time_limit=2.0))
    gen.generate(cfg, tmp_path / "ref", workers=1, progress=False)
    ref = gen.merge(tmp_path / "ref")
    run = tmp_path / "run"
    shutil.copytree(tmp_path / "ref", run)
    shard = gen.shard_path(run, 1)
    raw = shard.read_bytes()
    shard.write_bytes(raw[: len(raw) // 2])
    assert gen.read_shard_summary(shard) is None
    gen.generate(cfg, run, workers=1, progress=False)
    with h5py.File(ref, "r") as a, h5py.File(gen.merge(run), "r") as b:
        assert set(a) == set(b)
        for k in a:
            np.testing.assert_array_equal(a[k][()], b[k][()], err_msg=k)


# ----------------------------------------------------------------------------- atomic writes

# Writes that put a file in place at once: through a temporary name then os.replace / rename,
# through a helper that does, or into a folder orbax renames into place.
# Appends of JSON lines (metrics.jsonl) are not listed: a reader that skips a torn last line
# (train._read_metrics after patch P3) makes them safe.
_WRITE = re.compile(r"\.write_text\(|open\([^)]*[\"']wb?[\"']|np\.savez?\(|h5py\.File\([^)]*[\"']w[\"']|"
                    r"\.savefig\(|\)\.save\(|frames\[0\]\.save\(")
_ATOMIC_TARGET = re.compile(r"\btmp\b|\.tmp|_tmp|tempfile|mkstemp")


def _non_atomic_writes() -> list[str]:
    bad = []
    for path in sorted((REPO / "socdiff_jax").rglob("*.py")):
        lines = path.read_text().splitlines()
        for i, line in enumerate(lines):
            code = line.split("#", 1)[0]
            if not _WRITE.search(code):
                continue
            window = "\n".join(lines[i: i + 12])
            if _ATOMIC_TARGET.search(code) and re.search(r"os\.replace|\.replace\(|os\.rename", window):
                continue
            if "def atomic_write" in "\n".join(lines[max(0, i - 12): i]) or "fdopen" in code or "atomic" in code:
                continue  # inside io.atomic_write, or handed to an atomic helper (e.g. _atomic_save(path, fn))
            bad.append(f"{path.relative_to(REPO)}:{i + 1}: {line.strip()}")
    return bad


#: Writers that were not atomic until the P5 patch; each now passes the audit on its own.
KNOWN_NON_ATOMIC = (
    "socdiff_jax/train.py",  # metrics.jsonl rewrite on resume, summary.json
    "socdiff_jax/data/generate.py",  # data_card.json / data_card.md
    "socdiff_jax/data/testsets.py",  # checksums.json / testsets.json
    "socdiff_jax/scene/render.py",  # PNG / GIF written in place
)


def test_writers_outside_the_known_list_are_atomic():
    bad = [b for b in _non_atomic_writes() if not b.startswith(KNOWN_NON_ATOMIC)]
    assert not bad, "non-atomic writes:\n" + "\n".join(bad)


@pytest.mark.parametrize("module", KNOWN_NON_ATOMIC)
def test_known_non_atomic_writer(module):
    bad = [b for b in _non_atomic_writes() if b.startswith(module)]
    assert not bad, "non-atomic writes:\n" + "\n".join(bad)


def test_model_export_survives_a_crash_mid_write(tmp_path, monkeypatch):
    """save_model over an existing export dies while writing params: the old export still loads."""
    import jax

    from socdiff_jax import checkpoint

    from .conftest import tiny_model

    m = tiny_model()
    d = checkpoint.save_model(tmp_path / "m", m.params, m.model_cfg, m.diffusion_cfg, {"normalised": True})
    before = {p.name: p.read_bytes() for p in d.iterdir()}

    def dying_savez(file, **arrays):
        with open(file, "wb") as f:
            f.write(b"PK\x03\x04 half a zip")
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez", dying_savez)
    m2 = tiny_model(seed=1)
    with pytest.raises(OSError):
        checkpoint.save_model(d, m2.params, m2.model_cfg, m2.diffusion_cfg, {"normalised": True})
    monkeypatch.undo()
    assert {p.name: p.read_bytes() for p in d.iterdir() if p.name in before} == before
    jax.tree_util.tree_map(np.testing.assert_array_equal, checkpoint.load_model(d).params, m.params)
