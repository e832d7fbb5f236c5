"""Multi-process launch: settings validation, and 2 CPU processes on localhost joined by jax.distributed.

The two-process tests start 2 worker subprocesses (this file run as a script), each calling
`socdiff_jax.distributed.initialize` from SOCDIFF_* variables, with one CPU device each:
  (a) a jitted reduction over a (8, 5) array whose rows live 4 and 4 on the two processes
      (built both with make_array_from_process_local_data and with
      make_array_from_single_device_arrays) against numpy in float64;
  (b) two data-parallel steps of `train.make_train_iteration` (the step `train.train` runs) on a
      Mesh spanning both processes, so the batch is split 4 + 4 over the processes and the
      gradient all-reduce crosses them (gloo over TCP); loss, grad norm and parameters must
      equal a one-device run of the same global batch computed here, in this process.
Slow (not in CI): (c) host-local batches, each process feeding only its own half of the global
batch (make_array_from_process_local_data) to a jitted `train.train_step`, against one device;
(d) `train.train` end to end on 2 processes writing one run directory (interrupted at step 1
and resumed), against a one-process run.
Each worker has a timeout, so a hung collective fails the test instead of blocking CI.
"""
import json
import os
import pathlib
import socket
import subprocess
import sys
import time

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import numpy as np
import pytest

from socdiff_jax import distributed

HERE = pathlib.Path(__file__).resolve()
ROWS = 4  # rows of the reduction test per process (divisible by the local device count)
COLS = 5
WORKER_TIMEOUT_S = 240  # a hung collective is killed after this


# ----------------------------------------------------------------- fixtures shared with the workers


def _process_rows(pid: int) -> np.ndarray:
    """(ROWS, COLS) float32 rows that process pid contributes to the global array."""
    return np.random.default_rng(100 + pid).normal(size=(ROWS, COLS)).astype(np.float32)


def _tiny_cfg(**kw):
    from socdiff_jax import diffusion, model, train

    # SGD, not Adam: Adam turns rounding-level gradient differences into +-lr steps.
    base = dict(model=model.UNetConfig(dims=(8,), horizon=8, num_res_blocks=1),
                diffusion=diffusion.DiffusionConfig(T=16), optimizer="sgd", lr=0.05, momentum=0.9,
                warmup=0, batch=8, steps=2, ema_decay=0.9, grad_clip=1.0, log_every=1, ckpt_every=2, seed=3)
    base.update(kw)
    return train.TrainConfig(**base)


def _tiny_data() -> np.ndarray:
    """(16, 8, 7) float32 model-space trajectories in [-1, 1]."""
    return np.random.default_rng(7).uniform(-1, 1, (16, 8, 7)).astype(np.float32)


def _tiny_state(cfg):
    """A TrainState for cfg from numpy draws (flax's eager init costs ~10 s on a busy CPU)."""
    import jax
    import jax.numpy as jnp

    from socdiff_jax import train

    shapes = jax.eval_shape(lambda: train.init_state(cfg))
    rng = np.random.default_rng(11)
    params = jax.tree_util.tree_map(lambda s: jnp.asarray(0.3 * rng.normal(size=s.shape), s.dtype), shapes.params)
    return train.TrainState(step=jnp.zeros((), jnp.int32), params=params,
                            opt_state=train.make_optimizer(cfg).init(params),
                            ema_params=jax.tree_util.tree_map(jnp.array, params), key=jax.random.PRNGKey(cfg.seed))


def _run_steps(cfg, mesh, n: int):
    """n steps of train.make_train_iteration on mesh -> (losses, grad norms, params leaves)."""
    import jax
    from jax.sharding import NamedSharding, PartitionSpec as P

    from socdiff_jax import train

    repl = NamedSharding(mesh, P())
    state = jax.device_put(_tiny_state(cfg), repl)
    data = jax.device_put(_tiny_data(), repl)
    it = train.make_train_iteration(cfg, mesh)
    losses, norms = [], []
    for _ in range(n):
        state, m = it(state, data)
        losses.append(float(m["loss"]))
        norms.append(float(m["grad_norm"]))
    leaves = [np.asarray(x) for x in jax.tree_util.tree_leaves((state.params, state.ema_params))]
    return losses, norms, leaves


# ----------------------------------------------------------------- the worker (runs in a subprocess)


def _worker(out_dir: str) -> None:
    """One process of the 2-process job: join, reduce, train; write results_<pid>.json / .npz."""
    t0 = time.perf_counter()
    info = distributed.initialize(timeout_s=120)
    import jax
    import jax.numpy as jnp
    from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

    from socdiff_jax import train

    pid = info.process_index
    res = {"info": [info.process_index, info.process_count, info.local_device_count, info.global_device_count],
           "collectives": jax.config.jax_cpu_collectives_implementation, "join_s": time.perf_counter() - t0}
    res["again_same"] = distributed.initialize() == info  # joining the same job again is a no-op
    try:
        distributed.initialize(process_id=1 - pid)
        res["again_other"] = "no error"
    except RuntimeError as exc:
        res["again_other"] = str(exc)

    # (a) a global (2*ROWS, COLS) array; this process holds rows [ROWS*pid, ROWS*(pid+1)).
    mesh = Mesh(np.asarray(jax.devices()), ("data",))
    rows = NamedSharding(mesh, P("data"))
    local = _process_rows(pid)
    shape = (info.process_count * ROWS, COLS)
    g1 = jax.make_array_from_process_local_data(rows, local, shape)
    # one block per local device, cut from this process's rows at the global offsets jax asks for
    blocks = []
    for dev, idx in rows.addressable_devices_indices_map(shape).items():
        lo, hi = idx[0].start - ROWS * pid, idx[0].stop - ROWS * pid
        assert 0 <= lo < hi <= ROWS, (idx, pid)
        blocks.append(jax.device_put(local[lo:hi], dev))
    g2 = jax.make_array_from_single_device_arrays(shape, rows, blocks)

    def reduction(x):
        w = jnp.arange(1, x.shape[0] + 1, dtype=x.dtype)  # row weights: catches misplaced rows
        return {"sum": jnp.sum(x), "gram": x.T @ x, "weighted": w @ x}

    # replicated outputs: every process can read the whole answer
    reduce_jit = jax.jit(reduction, out_shardings=NamedSharding(mesh, P()))
    res["reduce"] = {k: np.asarray(v).tolist() for k, v in reduce_jit(g1).items()}
    res["reduce_single_device_arrays"] = {k: np.asarray(v).tolist() for k, v in reduce_jit(g2).items()}
    res["global_is_cross_process"] = sorted({d.process_index for d in g1.sharding.device_set})

    # (b) train.train's step on a mesh of every device of both processes.
    res["default_mesh_devices"] = int(train.make_mesh().devices.size)
    tmesh = train.make_mesh(jax.devices())
    t1 = time.perf_counter()
    losses, norms, leaves = _run_steps(_tiny_cfg(), tmesh, 2)
    res.update(losses=losses, grad_norms=norms, train_s=time.perf_counter() - t1,
               train_mesh_processes=sorted({d.process_index for d in tmesh.devices.flat}))
    np.savez(pathlib.Path(out_dir) / f"params_{pid}.npz", *leaves)
    (pathlib.Path(out_dir) / f"results_{pid}.json").write_text(json.dumps(res))
    print(f"WORKER_OK {pid} {time.perf_counter() - t0:.1f}s", flush=True)


def _global_batch() -> np.ndarray:
    """(8, 8, 7) fixed global batch for the host-local feeding test (process p feeds rows 4p..4p+3)."""
    return _tiny_data()[:8]


def _local_batch_steps(mesh, rows: np.ndarray | None, n: int):
    """n jitted train.train_step calls on one fixed batch: (8,8,7) numpy (one device) or this
    process's rows of it (several processes) -> (losses, params leaves)."""
    import jax
    from jax.sharding import NamedSharding, PartitionSpec as P

    from socdiff_jax import diffusion, train

    cfg = _tiny_cfg()
    repl = NamedSharding(mesh, P())
    shard = NamedSharding(mesh, P("data"))
    shape = _global_batch().shape
    batch = jax.make_array_from_process_local_data(shard, _global_batch() if rows is None else rows, shape)
    schedule = diffusion.schedule_from_config(cfg.diffusion)
    step = jax.jit(lambda s, b: train.train_step(s, b, cfg, schedule), out_shardings=(repl, repl))
    state = jax.device_put(_tiny_state(cfg), repl)
    losses = []
    for _ in range(n):
        state, m = step(state, batch)
        losses.append(float(m["loss"]))
    return losses, [np.asarray(x) for x in jax.tree_util.tree_leaves((state.params, state.ema_params))]


def _worker_slow(out_dir: str, mode: str) -> None:
    """Slow-test worker: mode "local_batch" (c) or "train" (d)."""
    info = distributed.initialize(timeout_s=120)
    import jax

    from socdiff_jax import train

    pid, out = info.process_index, pathlib.Path(out_dir)
    if mode == "local_batch":
        half = _global_batch().shape[0] // info.process_count
        rows = _global_batch()[pid * half:(pid + 1) * half]
        losses, leaves = _local_batch_steps(train.make_mesh(jax.devices()), rows, 2)
        np.savez(out / f"params_{pid}.npz", *leaves)
        (out / f"results_{pid}.json").write_text(json.dumps({"losses": losses}))
    else:
        if train.make_mesh().devices.size != jax.device_count():
            print(f"train.make_mesh() spans {train.make_mesh().devices.size} of {jax.device_count()} devices")
            sys.exit(3)
        s1 = train.train(_tiny_cfg(), _tiny_data(), out / "run", progress=False, stop_at_step=1)
        s2 = train.train(_tiny_cfg(), _tiny_data(), out / "run", progress=False)
        (out / f"results_{pid}.json").write_text(json.dumps(
            {"first": [s1.steps, s1.resumed_from], "second": [s2.steps, s2.resumed_from, s2.final_loss],
             "model_dir": s2.model_dir}))
    print(f"WORKER_OK {pid}", flush=True)


# ----------------------------------------------------------------- launching


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _launch(out_dir, n: int = 2, mode: str = "ci", local_devices: int = 1) -> list:
    """Start n worker processes of this file on localhost (local_devices CPU devices each) -> Popen list."""
    port = _free_port()
    procs = []
    for pid in range(n):
        env = {k: v for k, v in os.environ.items() if not k.startswith("SOCDIFF_")}
        env.update(JAX_PLATFORMS="cpu", SOCDIFF_COORDINATOR=f"127.0.0.1:{port}", SOCDIFF_NUM_PROCESSES=str(n),
                   SOCDIFF_PROCESS_ID=str(pid))
        env.pop("XLA_FLAGS", None)
        if local_devices > 1:
            env["XLA_FLAGS"] = f"--xla_force_host_platform_device_count={local_devices}"
        procs.append(subprocess.Popen([sys.executable, str(HERE), str(out_dir), mode], env=env, stdout=subprocess.PIPE,
                                      stderr=subprocess.STDOUT, text=True))
    return procs


def _wait(procs, timeout_s: float) -> list[str]:
    """Wait for every worker (kill all at the deadline) -> their outputs; fail on a non-zero exit."""
    deadline = time.monotonic() + timeout_s
    outs, failed = [], []
    for pid, p in enumerate(procs):
        try:
            out, _ = p.communicate(timeout=max(1.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            for q in procs:
                q.kill()
            out, _ = p.communicate()
            failed.append(f"process {pid} timed out after {timeout_s} s")
        outs.append(out)
        if p.returncode != 0:
            failed.append(f"process {pid} exit {p.returncode}")
    if failed:
        pytest.fail("; ".join(failed) + "\n" + "\n----\n".join(o[-3000:] for o in outs))
    return outs


def _two_process_job(out: pathlib.Path, local_devices: int = 1):
    """Run the 2-process job; meanwhile compute the one-device reference here. -> (results, params, ref)."""
    import jax

    t0 = time.perf_counter()
    procs = _launch(out, local_devices=local_devices)
    try:
        from socdiff_jax import train

        ref = _run_steps(_tiny_cfg(), train.make_mesh(jax.devices()[:1]), 2)
    finally:
        _wait(procs, WORKER_TIMEOUT_S)
    wall = time.perf_counter() - t0
    results = [json.loads((out / f"results_{pid}.json").read_text()) for pid in range(2)]
    params = []
    for pid in range(2):
        with np.load(out / f"params_{pid}.npz") as z:
            params.append([z[f"arr_{i}"] for i in range(len(z.files))])
    print(f"two-process run: {wall:.1f} s wall, worker train {results[0]['train_s']:.1f} s")
    return results, params, ref


@pytest.fixture(scope="module")
def two_process_run(tmp_path_factory):
    """The CI job: 2 processes with one CPU device each."""
    return _two_process_job(tmp_path_factory.mktemp("dist"))


# ----------------------------------------------------------------- settings (no processes started)


def test_resolve_settings_from_environment():
    env = {distributed.ENV_COORDINATOR: "10.0.0.1:1234", distributed.ENV_NUM_PROCESSES: "4",
           distributed.ENV_PROCESS_ID: "3", distributed.ENV_LOCAL_DEVICE_IDS: "0,1"}
    s = distributed.resolve_settings(environ=env)
    assert s == distributed.LaunchSettings("10.0.0.1:1234", 4, 3, (0, 1))
    # arguments win over the environment
    s = distributed.resolve_settings(process_id=1, local_device_ids=[2], environ=env)
    assert s.process_id == 1 and s.local_device_ids == (2,)
    assert distributed.resolve_settings(environ={}) is None
    assert distributed.resolve_settings(environ={distributed.ENV_NUM_PROCESSES: "1"}) is None


@pytest.mark.parametrize("env, match", [
    ({"SOCDIFF_NUM_PROCESSES": "2", "SOCDIFF_PROCESS_ID": "0"}, "SOCDIFF_COORDINATOR not set"),
    ({"SOCDIFF_COORDINATOR": "h:1", "SOCDIFF_PROCESS_ID": "0"}, "SOCDIFF_NUM_PROCESSES not set"),
    ({"SOCDIFF_COORDINATOR": "h:1", "SOCDIFF_NUM_PROCESSES": "2"}, "SOCDIFF_PROCESS_ID not set"),
    ({"SOCDIFF_COORDINATOR": "h:1", "SOCDIFF_NUM_PROCESSES": "2", "SOCDIFF_PROCESS_ID": "2"},
     "SOCDIFF_PROCESS_ID=2 out of range"),
    ({"SOCDIFF_COORDINATOR": "h:1", "SOCDIFF_NUM_PROCESSES": "two", "SOCDIFF_PROCESS_ID": "0"},
     "SOCDIFF_NUM_PROCESSES must be an integer"),
    ({"SOCDIFF_COORDINATOR": "h:1", "SOCDIFF_NUM_PROCESSES": "0", "SOCDIFF_PROCESS_ID": "0"},
     "SOCDIFF_NUM_PROCESSES must be >= 1"),
    ({"SOCDIFF_COORDINATOR": "h:1", "SOCDIFF_NUM_PROCESSES": "2", "SOCDIFF_PROCESS_ID": "-1"},
     "SOCDIFF_PROCESS_ID must be >= 0"),
    ({"SOCDIFF_COORDINATOR": "hostonly", "SOCDIFF_NUM_PROCESSES": "2", "SOCDIFF_PROCESS_ID": "0"},
     "SOCDIFF_COORDINATOR must be 'host:port'"),
    ({"SOCDIFF_COORDINATOR": "h:70000", "SOCDIFF_NUM_PROCESSES": "2", "SOCDIFF_PROCESS_ID": "0"},
     "SOCDIFF_COORDINATOR must be 'host:port'"),
    ({"SOCDIFF_NUM_PROCESSES": "1", "SOCDIFF_PROCESS_ID": "1"}, "the only process is 0"),
    ({"SOCDIFF_COORDINATOR": "h:1", "SOCDIFF_NUM_PROCESSES": "2", "SOCDIFF_PROCESS_ID": "0",
      "SOCDIFF_LOCAL_DEVICE_IDS": "0,0"}, "SOCDIFF_LOCAL_DEVICE_IDS must list distinct"),
])
def test_resolve_settings_rejects_inconsistent_environment(env, match):
    with pytest.raises(ValueError, match=match):
        distributed.resolve_settings(environ=env)


def test_resolve_settings_names_the_argument():
    with pytest.raises(ValueError, match="argument process_id=5 out of range"):
        distributed.resolve_settings("h:1", 2, 5, environ={})
    with pytest.raises(ValueError, match="argument num_processes must be an integer"):
        distributed.resolve_settings("h:1", True, 0, environ={})


def test_initialize_without_settings_is_single_process(monkeypatch):
    for var in (distributed.ENV_COORDINATOR, distributed.ENV_NUM_PROCESSES, distributed.ENV_PROCESS_ID):
        monkeypatch.delenv(var, raising=False)
    import jax

    got = distributed.initialize()
    assert got == distributed.DistributedInfo(0, 1, jax.local_device_count(), jax.device_count())
    assert got.is_primary and not jax.distributed.is_initialized()
    assert distributed.set_cpu_collectives() in ("gloo", "mpi", "megascale")


def test_initialize_after_jax_started_says_so():
    import jax

    jax.devices()  # the backend is running: too late to join a job
    with pytest.raises(RuntimeError, match=r"process 1 of 2, coordinator 127.0.0.1:9.*must be called before"):
        distributed.initialize("127.0.0.1:9", 2, 1)


# ----------------------------------------------------------------- two CPU processes


def _check_join(results, local_devices: int) -> None:
    for pid, r in enumerate(results):
        assert r["info"] == [pid, 2, local_devices, 2 * local_devices]
        assert r["collectives"] == "gloo"
        assert r["again_same"] and "already initialised" in r["again_other"]
        assert r["global_is_cross_process"] == [0, 1] and r["train_mesh_processes"] == [0, 1]


def _check_reduction(results) -> None:
    x = np.concatenate([_process_rows(0), _process_rows(1)]).astype(np.float64)
    want = {"sum": x.sum(), "gram": x.T @ x, "weighted": np.arange(1, x.shape[0] + 1) @ x}
    for r in results:
        for got in (r["reduce"], r["reduce_single_device_arrays"]):
            for k, v in want.items():
                np.testing.assert_allclose(np.asarray(got[k]), v, rtol=1e-5, atol=1e-5, err_msg=k)
    # only the two halves together give the answer: neither process's rows alone do
    assert abs(float(np.float64(_process_rows(0).sum())) - want["sum"]) > 1e-3


def _check_train(results, params, ref) -> None:
    ref_losses, ref_norms, ref_leaves = ref
    assert ref_losses[0] != ref_losses[1]  # the step changed something
    for r, leaves in zip(results, params):
        # float32, all-reduce of 2 partial sums vs one reduction: rounding-level differences only
        np.testing.assert_allclose(r["losses"], ref_losses, rtol=1e-5)
        np.testing.assert_allclose(r["grad_norms"], ref_norms, rtol=1e-4)
        assert len(leaves) == len(ref_leaves)
        for a, b in zip(leaves, ref_leaves):
            np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-6)
    for a, b in zip(params[0], params[1]):  # both processes hold the same replicated state
        np.testing.assert_array_equal(a, b)


def test_two_processes_join(two_process_run):
    _check_join(two_process_run[0], 1)


def test_global_reduction_matches_numpy(two_process_run):
    _check_reduction(two_process_run[0])


def test_train_step_across_processes_equals_one_device(two_process_run):
    _check_train(*two_process_run)


@pytest.mark.slow
def test_two_processes_with_two_devices_each(tmp_path):
    """The CI job again with 2 CPU devices per process: mesh of 4, batch 2 per device."""
    results, params, ref = _two_process_job(tmp_path, local_devices=2)
    _check_join(results, 2)
    _check_reduction(results)
    _check_train(results, params, ref)


def test_train_default_mesh_spans_all_processes(two_process_run):
    results, _, _ = two_process_run
    assert [r["default_mesh_devices"] for r in results] == [r["info"][3] for r in results]


@pytest.mark.slow
def test_host_local_batches_equal_one_device(tmp_path):
    import jax

    from socdiff_jax import train

    procs = _launch(tmp_path, mode="local_batch")
    try:
        ref_losses, ref_leaves = _local_batch_steps(train.make_mesh(jax.devices()[:1]), None, 2)
    finally:
        _wait(procs, 2 * WORKER_TIMEOUT_S)
    for pid in range(2):
        got = json.loads((tmp_path / f"results_{pid}.json").read_text())
        np.testing.assert_allclose(got["losses"], ref_losses, rtol=1e-5)
        with np.load(tmp_path / f"params_{pid}.npz") as z:
            for i, b in enumerate(ref_leaves):
                np.testing.assert_allclose(z[f"arr_{i}"], b, rtol=1e-4, atol=1e-6)
    assert ref_losses[0] != ref_losses[1]


@pytest.mark.slow
def test_train_end_to_end_on_two_processes_equals_one_process(tmp_path):
    import jax

    from socdiff_jax import checkpoint, train

    procs = _launch(tmp_path, mode="train")
    try:
        ref = train.train(_tiny_cfg(), _tiny_data(), tmp_path / "ref", progress=False, devices=jax.devices()[:1])
    finally:
        _wait(procs, 2 * WORKER_TIMEOUT_S)
    run = tmp_path / "run"
    for pid in range(2):
        got = json.loads((tmp_path / f"results_{pid}.json").read_text())
        assert got["first"] == [1, 0] and got["second"][:2] == [2, 1]
        np.testing.assert_allclose(got["second"][2], ref.final_loss, rtol=1e-5)
        assert pathlib.Path(got["model_dir"]) == run / checkpoint.EXPORT_DIR
    # one writer: one record per step, not one per process
    assert [json.loads(x)["step"] for x in (run / "metrics.jsonl").read_text().splitlines()] == [1, 2]
    assert (run / "summary.json").is_file()
    a, b = checkpoint.load_model(run / checkpoint.EXPORT_DIR), checkpoint.load_model(ref.model_dir)
    assert a.meta["complete"] and a.meta["step"] == 2
    for x, y in zip(jax.tree_util.tree_leaves(a.params), jax.tree_util.tree_leaves(b.params)):
        np.testing.assert_allclose(x, y, rtol=1e-4, atol=1e-6)


if __name__ == "__main__":
    if sys.argv[2] == "ci":
        _worker(sys.argv[1])
    else:
        _worker_slow(sys.argv[1], sys.argv[2])
