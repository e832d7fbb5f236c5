"""Sharded generation: kill-and-resume gives the uninterrupted run's trajectories; HDF5 keys
follow M-pi-nets; every stored trajectory passes the problem's own final check."""
import os
import signal
import subprocess
import sys
import time

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import h5py
import numpy as np
import pytest

from socdiff_jax.data import generate as gen
from socdiff_jax.data.global_expert import GlobalExpertConfig

MPINETS_KEYS = ("global_solutions", "cuboid_centers", "cuboid_dims", "cuboid_quaternions",
                "cylinder_centers", "cylinder_radii", "cylinder_heights", "cylinder_quaternions")
N, SHARD, SEED = 8, 2, 3


def _cfg():
    return gen.GenerationConfig(scenes=("toy",), n=N, seed=SEED, shard_size=SHARD,
                                expert=GlobalExpertConfig(time_limit=5.0))


def _read(path):
    with h5py.File(path, "r") as f:
        return {k: f[k][()] for k in f.keys()}


def _kill_and_resume(tmp_path, resume_workers):
    ref_dir, run_dir = tmp_path / "ref", tmp_path / "run"
    card = gen.generate(_cfg(), ref_dir, workers=1, progress=False)
    ref = _read(gen.merge(ref_dir))
    assert card["attempted"] == N and card["global_solved"] == len(ref["global_solutions"]) > 0

    base = [sys.executable, "-m", "socdiff_jax.cli", "data", "generate", "--scenes", "toy", "--n", str(N),
            "--shard-size", str(SHARD), "--seed", str(SEED), "--out", str(run_dir), "--no-merge"]
    cmd = base + ["--workers", "1", "--shard-delay", "3"]
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    first = gen.shard_path(run_dir, 0)
    deadline = time.time() + 120
    while not first.exists() and time.time() < deadline and proc.poll() is None:
        time.sleep(0.1)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    done = sorted((run_dir / "shards").glob("shard_*.h5"))
    assert 1 <= len(done) < N // SHARD, done  # killed mid-run
    # Resume: the remaining shards only.
    mtimes = {p: p.stat().st_mtime_ns for p in done}
    if resume_workers == 1:
        gen.generate(_cfg(), run_dir, workers=1, progress=False)
    else:
        subprocess.run(base + ["--workers", str(resume_workers)], env=env, check=True,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    assert all(p.stat().st_mtime_ns == t for p, t in mtimes.items())  # finished shards untouched
    got = _read(gen.merge(run_dir))
    assert set(got) == set(ref)
    for k in ref:
        np.testing.assert_array_equal(got[k], ref[k], err_msg=k)


def test_kill_and_resume_matches_uninterrupted(tmp_path):
    _kill_and_resume(tmp_path, resume_workers=1)


@pytest.mark.slow
def test_kill_and_resume_with_spawned_workers(tmp_path):
    _kill_and_resume(tmp_path, resume_workers=2)


def test_hdf5_layout_and_trajectories_pass_final_check(tmp_path):
    cfg = gen.GenerationConfig(scenes=("toy",), n=3, seed=5, shard_size=3)
    gen.generate(cfg, tmp_path, workers=1, progress=False)
    merged = gen.merge(tmp_path)
    with h5py.File(merged, "r") as f:
        for k in MPINETS_KEYS + ("scene_type", "problem_type", "start", "goal"):
            assert k in f, k
        n = f["global_solutions"].shape[0]
        assert f["global_solutions"].shape == (n, 50, 7) and f["global_solutions"].dtype == np.float32
        assert f["cuboid_centers"].shape == (n, 40, 3) and f["cylinder_radii"].shape == (n, 40, 1)
        sols, idx = f["global_solutions"][()], f["problem_index"][()]
        np.testing.assert_array_equal(sols[:, 0], f["start"][()])
        np.testing.assert_array_equal(sols[:, -1], f["goal"][()])
    assert n >= 1
    for traj, i in zip(sols, idx):
        _, _, _, prob = gen.make_problem(cfg, int(i))
        # Independent re-check: the toy's balls against a fine linear interpolation.
        fine = np.concatenate([a + np.linspace(0, 1, 50)[:, None] * (b - a) for a, b in zip(traj[:-1], traj[1:])])
        assert all(prob.is_valid(q) for q in fine.astype(np.float64))
    card = (tmp_path / "data_card.json").read_text()
    assert "trajectories_per_s_per_core" in card and (tmp_path / "data_card.md").exists()


def test_testset_deterministic_and_checksummed(tmp_path):
    from socdiff_jax.data import testsets

    a = testsets.build_testsets(tmp_path / "a", seed=1, size=2, mix={"toy": 1}, time_limit=2.0, progress=False)
    b = testsets.build_testsets(tmp_path / "b", seed=1, size=2, mix={"toy": 1}, time_limit=2.0, progress=False)
    assert a["global"]["size"] == 2 and a["hybrid"]["size"] >= 1
    for name in ("global", "hybrid", "both"):
        assert a[name]["checksum"] == b[name]["checksum"], name
    assert testsets.verify_checksums(tmp_path / "a") == {"global": True, "hybrid": True, "both": True}
    with h5py.File(tmp_path / "a" / "hybrid.h5", "r") as f:
        # Hindsight goal: the stored goal pose is the FK of the hybrid trajectory's last configuration.
        from socdiff_jax.scene.io import right_gripper_pose

        for traj, pos in zip(f["hybrid_solutions"][()], f["goal_position"][()]):
            np.testing.assert_allclose(right_gripper_pose(traj[-1].astype(np.float64))[0], pos, atol=1e-4)
    # The checksum sees a changed trajectory.
    with h5py.File(tmp_path / "a" / "global.h5", "r+") as f:
        f["global_solutions"][0, 10, 0] += 1e-3
    assert testsets.verify_checksums(tmp_path / "a")["global"] is False
    assert sum(testsets.scene_counts(1800).values()) == 1800
    assert testsets.scene_counts(1800) == {"tabletop": 600, "cubby": 300, "merged_cubby": 300, "dresser": 600}


def test_per_scene_checkers_follow_each_problems_own_scene(monkeypatch):
    """Regression: a scene slot filled from two scenes must not check problem 2 in scene 1."""
    import pathlib

    from socdiff_jax.check import MeshChecker
    from socdiff_jax.data import generate as gen
    from socdiff_jax.scene import generate as scene_generate, io

    ex = pathlib.Path(__file__).resolve().parents[1] / "examples"
    specs = [io.load_problem(ex / "cubby_task_oriented.json"), io.load_problem(ex / "dresser_task_oriented.json")]
    monkeypatch.setattr(scene_generate, "generate_problems_per_scene", lambda *a, **k: list(specs))
    cfg = gen.GenerationConfig(scenes=("cubby",), n=2, per_scene=2)
    cache = gen._SlotCache(cfg)
    probes = np.concatenate([s.start[None] for s in specs] + [s.goal_q[None] for s in specs])
    for i, spec in enumerate(specs):
        prob = cache.problem(i)[3]
        own = MeshChecker(gen._NumpyScene(io.filtered_obstacles(spec)))
        np.testing.assert_array_equal(prob.mesh.configs_valid(probes), own.configs_valid(probes))
    assert len(cache.checkers) == 2


def test_hybrid_expert_option_selects_the_planned_expert(monkeypatch, tmp_path):
    """--hybrid-expert planned calls plan_hybrid_planned with the problem's obstacles and seed; the
    default keeps config.json as before the option (old runs resume), and bad names are refused."""
    import pathlib

    from socdiff_jax.data import hybrid_planned
    from socdiff_jax.data.hybrid_expert import HybridResult
    from socdiff_jax.scene import generate as scene_generate, io

    ex = pathlib.Path(__file__).resolve().parents[1] / "examples"
    specs = [io.load_problem(ex / "cubby_task_oriented.json"), io.load_problem(ex / "dresser_task_oriented.json")]
    monkeypatch.setattr(scene_generate, "generate_problems_per_scene", lambda *a, **k: list(specs))
    calls = []

    def spy(start, pos, quat, is_valid, **kw):
        calls.append(kw)
        return HybridResult(None, "no_path")

    monkeypatch.setattr(hybrid_planned, "plan_hybrid_planned", spy)
    cfg = gen.GenerationConfig(scenes=("cubby",), n=2, per_scene=2, shard_size=2, hybrid_expert="planned",
                               expert=GlobalExpertConfig(time_limit=1.0))
    (tmp_path / "shards").mkdir()
    summary = gen.run_shard(cfg, 0, tmp_path)
    assert len(calls) == 2 and [a["hybrid_status"] for a in summary["attempts"]] == ["no_path", "no_path"]
    for i, kw in enumerate(calls):
        assert kw["seed"] == gen.problem_seed(cfg, i)
        np.testing.assert_array_equal(kw["obstacles"]["cuboid_centers"], io.filtered_obstacles(specs[i])["cuboid_centers"])
    assert cfg.to_json()["hybrid_expert"] == "planned"
    assert gen.GenerationConfig.from_json(cfg.to_json()) == cfg
    old = gen.GenerationConfig(scenes=("cubby",), n=2).to_json()
    assert "hybrid_expert" not in old and gen.GenerationConfig.from_json(old).hybrid_expert == "simple"
    with pytest.raises(ValueError, match="hybrid_expert"):
        gen.GenerationConfig(hybrid_expert="fabrics")


def test_testsets_with_the_planned_hybrid_expert(tmp_path):
    """`hybrid_expert="planned"` changes only the hybrid verdicts: the same seed gives the same
    problems (global set equal to the simple build's), and the build records which expert decided."""
    from socdiff_jax.data import testsets

    kw = dict(seed=1, size=2, mix={"toy": 1}, time_limit=2.0, progress=False)
    simple = testsets.build_testsets(tmp_path / "s", **kw)
    planned = testsets.build_testsets(tmp_path / "p", hybrid_expert="planned", **kw)
    assert planned["hybrid_expert"] == "planned" and simple["hybrid_expert"] == "simple"
    a, b = testsets.read_set(tmp_path / "s" / "global.h5"), testsets.read_set(tmp_path / "p" / "global.h5")
    for k in ("start", "goal", "goal_position", "cuboid_centers", "cylinder_centers", "global_solutions"):
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)  # the global set also stores hybrid columns
    assert planned["hybrid"]["size"] >= 1
    with h5py.File(tmp_path / "p" / "hybrid.h5", "r") as f:
        from socdiff_jax.scene.io import right_gripper_pose

        for traj, pos in zip(f["hybrid_solutions"][()], f["goal_position"][()]):
            np.testing.assert_allclose(right_gripper_pose(traj[-1].astype(np.float64))[0], pos, atol=1e-4)
    with pytest.raises(ValueError, match="hybrid_expert"):
        testsets.build_testsets(tmp_path / "x", hybrid_expert="fabrics", **kw)


def test_testsets_stop_a_family_once_every_set_is_full(tmp_path):
    """The attempt factor is a cap: the builder runs a family's shards in rounds and stops once every
    rule has its count, so a generous factor gives the same sets (checksums) as a tight one."""
    from socdiff_jax.data import testsets

    kw = dict(seed=1, size=2, mix={"toy": 1}, time_limit=2.0, progress=False, shard_size=1)
    tight = testsets.build_testsets(tmp_path / "t", attempt_factor=1.5, **kw)
    loose = testsets.build_testsets(tmp_path / "l", attempt_factor=20.0, **kw)
    for name in ("global", "hybrid", "both"):
        assert tight[name]["checksum"] == loose[name]["checksum"], name
    per = loose["global"]["per_scene"]["toy"]
    assert per["attempt_cap"] == 42 and per["attempted"] < per["attempt_cap"]
    assert (tight["attempt_factor"], loose["attempt_factor"]) == (1.5, 20.0)  # the record names the cap
    assert len(list((tmp_path / "l" / "runs" / "toy" / "shards").glob("*.h5"))) == per["attempted"]


def test_testsets_with_solutions_in_an_archive(tmp_path):
    """solutions="archive": the set files hold no solution arrays, the compact archive beside each does
    (1e-3 rad steps); the checksum covers both, evaluation loads the problems, and the hindsight goal
    configuration comes from the archive."""
    from socdiff_jax import evaluate as ev
    from socdiff_jax.commands import view
    from socdiff_jax.data import testsets

    kw = dict(seed=1, size=2, mix={"toy": 1}, time_limit=2.0, progress=False)
    inline = testsets.build_testsets(tmp_path / "i", **kw)
    arch = testsets.build_testsets(tmp_path / "a", solutions="archive", **kw)
    assert arch["solutions"] == "archive" and testsets.verify_checksums(tmp_path / "a") == {
        "global": True, "hybrid": True, "both": True}
    for name in ("global", "hybrid", "both"):
        with h5py.File(tmp_path / "a" / f"{name}.h5", "r") as f:
            assert "global_solutions" not in f and f.attrs["solutions_file"] == f"{name}_solutions.npz"
        a, b = testsets.read_set(tmp_path / "i" / f"{name}.h5"), testsets.read_set(tmp_path / "a" / f"{name}.h5")
        assert set(a) == set(b)
        np.testing.assert_allclose(b["hybrid_solutions"], a["hybrid_solutions"], atol=5.1e-4)
        np.testing.assert_array_equal(b["start"], a["start"])
    specs = ev.load_testset(tmp_path / "a" / "hybrid.h5", use_goal_q=True)
    want = testsets.read_set(tmp_path / "a" / "hybrid.h5")["hybrid_solutions"][:, -1]
    np.testing.assert_allclose([s.goal_q for s in specs], want, atol=1e-6)
    first = testsets.read_set(tmp_path / "a" / "hybrid.h5")["hybrid_solutions"][0]
    np.testing.assert_allclose(view.expert_trajectory(str(tmp_path / "a" / "hybrid.h5"), 0), first, atol=1e-6)
    assert inline["solutions"] == "inline"
    with pytest.raises(ValueError, match="solutions"):
        testsets.build_testsets(tmp_path / "x", solutions="zip", **kw)
