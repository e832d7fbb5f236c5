"""The final selection (`check.select`): against a brute-force reference, and in worker processes (SelectPool)
against this process, on random scenes whose candidates pass, collide, leave the joint limits or are not finite."""
import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import numpy as np
import pytest

from socdiff_jax.check import MeshChecker
from socdiff_jax.check import select as check_select
from socdiff_jax.check.random_scenes import random_configs, random_scene

RES = 0.1  # coarser than the planner's 0.05 rad: fewer configurations, the same logic


def _job(rng, K=10, H=5):
    """(scene, (K, H, 7) candidates, (K,) costs): straight-ish paths between random configurations, a few
    pushed out of the limits, one not finite, costs with ties, a NaN and an inf."""
    scene = random_scene(rng, num_cuboids=int(rng.integers(2, 9)), num_cylinders=int(rng.integers(0, 4)))
    a, b = random_configs(rng, K), random_configs(rng, K)
    trajs = np.linspace(a, b, H, axis=1) + rng.normal(0, 0.02, (K, H, 7))
    out = rng.random(K) < 0.2
    trajs[out, int(rng.integers(H)), int(rng.integers(7))] += 4.0
    trajs[int(rng.integers(K)), 1, 2] = np.nan
    cost = np.round(rng.random(K), 1)  # ties: the stable order must hold
    cost[int(rng.integers(K))] = np.nan
    cost[int(rng.integers(K))] = np.inf
    return scene, trajs, cost


def _reference(scene, trajs, cost, max_checks=0):
    """What the planner's selection means, written plainly: candidates by ascending cost (NaN as +inf, ties in
    index order), non-finite paths dropped, the first whose full report is valid."""
    keys = [(c if np.isfinite(c) else np.inf, i) for i, c in enumerate(cost)]
    order = [i for _, i in sorted(keys)]
    finite = [i for i in order if np.all(np.isfinite(trajs[i]))]
    looked = finite[: max_checks or len(finite)]
    checker = MeshChecker(scene)
    for n, i in enumerate(looked, start=1):
        if checker.check_trajectory(trajs[i], resolution_rad=RES).valid:
            return i, True, n
    return order[0], False, len(looked)


@pytest.fixture(scope="module")
def jobs():
    rng = np.random.default_rng(21)
    return [_job(rng) for _ in range(8)]


def test_select_candidate_matches_the_reference(jobs):
    answers = []
    for scene, trajs, cost in jobs:
        for max_checks in (0, 3):
            want = _reference(scene, trajs, cost, max_checks)
            made = []

            def checker(scene=scene, made=made):
                made.append(MeshChecker(scene))
                return made[-1]

            got = check_select.select_candidate(checker, trajs, cost, max_checks=max_checks, resolution_rad=RES)
            assert got == want
            assert len(made) <= 1  # the model is built once, and only when a candidate needs the mesh test
            answers.append(got[1])
    assert 0 < sum(answers) < len(answers)  # both verdicts exercised


def test_select_candidate_skips_the_model_when_nothing_is_in_limits():
    trajs = np.zeros((3, 4, 7))
    trajs[:, 2, 0] = 9.0  # every candidate leaves joint 1's range
    called = []
    got = check_select.select_candidate(lambda: called.append(1), trajs, np.array([0.3, 0.1, 0.2]))
    assert got == (1, False, 3) and not called
    with pytest.raises(ValueError, match=r"\(K, H, 7\)"):
        check_select.select_candidate(lambda: None, trajs, np.zeros(2))


def test_pool_answers_equal_this_processs(jobs):
    want = [check_select.select_candidate(lambda s=s: MeshChecker(s), t, c, resolution_rad=RES) for s, t, c in jobs]
    with check_select.SelectPool(2) as pool:
        assert pool.select(jobs, resolution_rad=RES) == want
        assert pool.select(jobs[:3], max_checks=2, resolution_rad=RES) == [
            check_select.select_candidate(lambda s=s: MeshChecker(s), t, c, max_checks=2, resolution_rad=RES)
            for s, t, c in jobs[:3]]
        assert pool.fallbacks == 0
        # workers found dead at a batch's start are replaced without a word
        pool._procs[0].proc.kill()
        pool._procs[0].proc.wait()
        assert pool.select(jobs, resolution_rad=RES) == want and pool.fallbacks == 0
        # workers dying in a batch: their jobs are checked here, with a warning, and not lost
        for w in pool._procs:
            w.proc.kill()
            w.proc.wait()
        ready = pool._ready
        pool._ready = lambda: pool._procs  # as if they died after the batch's start
        with pytest.warns(RuntimeWarning, match="died"):
            assert pool.select(jobs, resolution_rad=RES) == want
        assert pool.fallbacks == len(jobs)
        pool._ready = ready
        assert pool.select(jobs[:2], resolution_rad=RES) == want[:2]  # and the next batch starts new workers
        assert pool.fallbacks == 0 and all(w.alive() for w in pool._procs)
    assert not pool._procs  # closed
    with pytest.raises(ValueError, match="workers"):
        check_select.SelectPool(0)


def test_checker_from_obstacle_arrays_is_the_scenes():
    from socdiff_jax.check import mujoco_model

    rng = np.random.default_rng(4)
    scene = random_scene(rng)
    a, b = MeshChecker(scene), MeshChecker(obstacles=mujoco_model.obstacle_arrays(scene))
    for name in ("geom_size", "geom_pos", "geom_quat", "geom_type"):
        np.testing.assert_array_equal(getattr(a.model, name), getattr(b.model, name))
    qs = random_configs(rng, 30)
    np.testing.assert_array_equal(a.configs_valid(qs), b.configs_valid(qs))
    with pytest.raises(ValueError, match="not both"):
        mujoco_model.build_spec(scene, obstacles=mujoco_model.obstacle_arrays(scene))


def test_an_unguarded_script_uses_its_workers(tmp_path):
    # the workers import only check.select, never the parent's main module, so a script without the
    # `if __name__ == "__main__":` guard gets its answers from them (multiprocessing's spawn reran such a script)
    import json
    import subprocess
    import sys

    script = tmp_path / "unguarded.py"
    script.write_text(
        "import json\nimport numpy as np\n"
        "from socdiff_jax.check import MeshChecker\nfrom socdiff_jax.check import select as cs\n"
        "from socdiff_jax.check.random_scenes import random_configs, random_scene\n"
        "print('the script ran')\n"
        "rng = np.random.default_rng(2)\n"
        "jobs = [(random_scene(rng), np.linspace(*random_configs(rng, 2), 4)[None].repeat(3, 0) + "
        "rng.normal(0, 0.3, (3, 4, 7)), rng.random(3)) for _ in range(3)]\n"
        "want = [cs.select_candidate(lambda s=s: MeshChecker(s), t, c, resolution_rad=0.1) for s, t, c in jobs]\n"
        "pool = cs.SelectPool(2)\n"
        "got = pool.select(jobs, resolution_rad=0.1)\n"
        "print(json.dumps({'same': got == want, 'got': got, 'fallbacks': pool.fallbacks}))\n")
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    r = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=300, env=env,
                       check=False)
    assert r.returncode == 0, r.stderr[-2000:]
    lines = r.stdout.strip().splitlines()
    out = json.loads(lines[-1])
    assert out["same"] and len(out["got"]) == 3 and out["fallbacks"] == 0
    assert lines.count("the script ran") == 1 and "died" not in r.stderr


def test_a_workers_error_is_raised_with_its_traceback(jobs):
    with check_select.SelectPool(1) as pool:
        bad = (jobs[0][0], np.zeros((2, 3, 7)), np.zeros(3))  # costs of the wrong length: a ValueError there
        with pytest.raises(Exception, match=r"\(K, H, 7\)"):
            pool.select([bad])


def test_a_jobs_frame_round_trips_exactly(jobs):
    # the pipe carries JSON and raw array bytes (no pickle): every number of a job comes back the same bits
    import io as _io

    from socdiff_jax.check import mujoco_model

    scene, t, c = jobs[0]
    args = (mujoco_model.obstacle_arrays(scene), False, np.asarray(t, np.float64), np.asarray(c), 3, 0.05)
    buf = _io.BytesIO()
    check_select._send(buf, *check_select._encode_job(args))
    buf.seek(0)
    back = check_select._decode_job(*check_select._recv(buf))
    assert back[1:2] + back[4:] == args[1:2] + args[4:]
    for a, b in ((back[2], args[2]), (back[3], args[3])):
        assert a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()
    for kind in ("cuboids", "cylinders"):
        assert len(back[0][kind]) == len(args[0][kind])
        for x, y in zip(back[0][kind], args[0][kind]):
            assert all(np.asarray(u).tobytes() == np.asarray(v, np.float64).tobytes() for u, v in zip(x, y))
    with pytest.raises(EOFError):
        check_select._recv(_io.BytesIO(buf.getvalue()[:-5]))
    with pytest.raises(TypeError, match="dtype"):
        check_select._send(_io.BytesIO(), {}, {"x": np.zeros(2, np.complex64)})


def test_pool_takes_costs_of_any_real_dtype(jobs):
    scene, t, c = jobs[0]
    ranks = np.argsort(np.argsort(c)).astype(np.int32)  # the same order as c, as int32
    want = check_select.select_candidate(lambda: MeshChecker(scene), t, c, resolution_rad=RES)
    with check_select.SelectPool(1) as pool:
        assert pool.select([(scene, t, ranks)], resolution_rad=RES) == [want] and pool.fallbacks == 0
