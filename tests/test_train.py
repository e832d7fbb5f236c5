"""Training: a tiny model overfits, checkpoints round-trip bit-exactly, resume repeats the curve."""
import json
import os
import pathlib
import shutil
import subprocess
import sys
import textwrap

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp
import pytest

from socdiff_jax import checkpoint, diffusion, model, train
from socdiff_jax.cli import InputError
from socdiff_jax.robot import panda

H = 8
# Single-level tiny U-Net: compiles fastest on CPU; down/up-sampling is covered in test_model.
CFG = train.TrainConfig(
    model=model.UNetConfig(dims=(16,), horizon=H, num_res_blocks=1),
    diffusion=diffusion.DiffusionConfig(T=32, kind="scaled_linear"),
    optimizer="adam", lr=1e-2, warmup=10, batch=64, steps=200, ema_decay=0.99,
    log_every=10, ckpt_every=50, keep_checkpoints=5, seed=0)


def _data(n=2, seed=0):
    """n straight-line trajectories between random configurations within joint limits (radians)."""
    rng = np.random.default_rng(seed)
    lo, hi = panda.JOINT_LIMITS[:, 0], panda.JOINT_LIMITS[:, 1]
    q0, q1 = rng.uniform(lo, hi, (2, n, 1, 7))
    s = np.linspace(0, 1, H)[None, :, None]
    return (q0 + (q1 - q0) * s).astype(np.float32)


def _metrics(run_dir):
    return [json.loads(line) for line in (pathlib.Path(run_dir) / "metrics.jsonl").read_text().splitlines()]


@pytest.fixture(scope="module")
def full_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("full")
    summary = train.train(CFG, _data(), out, progress=False)
    return out, summary


def test_tiny_model_overfits(full_run):
    out, summary = full_run
    recs = _metrics(out)
    assert [r["step"] for r in recs] == list(range(10, 201, 10))
    assert summary.steps == 200 and not summary.stopped_early
    assert recs[-1]["loss"] < 0.2 * recs[0]["loss"], (recs[0]["loss"], recs[-1]["loss"])
    assert all(np.isfinite(r["grad_norm"]) for r in recs)
    assert (out / "model" / "params.npz").is_file() and (out / "config.json").is_file()


def test_killed_run_resumes_on_the_same_curve(full_run, tmp_path):
    ref = _metrics(full_run[0])
    out = tmp_path / "run"
    s1 = train.train(CFG, _data(), out, progress=False, stop_at_step=100)
    assert s1.stopped_early and s1.steps == 100 and s1.model_dir is not None
    assert checkpoint.load_model(out / "model").meta["complete"] is False
    # Simulate a kill after step 100 was logged but before its checkpoint was written.
    shutil.rmtree(out / "checkpoints" / "100")
    s2 = train.train(CFG, _data(), out, progress=False)
    assert s2.resumed_from == 50 and s2.steps == 200
    got = _metrics(out)
    assert [r["step"] for r in got] == [r["step"] for r in ref]
    for a, b in zip(got, ref):
        assert a["loss"] == b["loss"] and a["grad_norm"] == b["grad_norm"], (a, b)
    # The final exports agree bit for bit.
    assert checkpoint.load_model(out / "model").meta["complete"] is True
    pa = checkpoint.load_model(out / "model").params
    pb = checkpoint.load_model(full_run[0] / "model").params
    jax.tree_util.tree_map(np.testing.assert_array_equal, pa, pb)


def test_resume_refuses_changed_config(full_run):
    with pytest.raises(InputError):
        train.train(dataclasses_replace(CFG, lr=2e-2), _data(), full_run[0], progress=False)


def dataclasses_replace(cfg, **kw):
    import dataclasses

    return dataclasses.replace(cfg, **kw)


def test_checkpoint_round_trip_bit_exact(tmp_path):
    mesh = train.make_mesh()
    it = train.make_train_iteration(CFG, mesh)
    repl = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec())
    # Committed, replicated inputs as in train(): the cached compiled step is reused.
    data = jax.device_put(jnp.asarray(diffusion.normalize(_data())), repl)
    state = jax.device_put(train.init_state(CFG), repl)
    for _ in range(2):
        state, _ = it(state, data)
    ref = jax.device_get(state)
    with ocp.CheckpointManager(tmp_path / "ck", options=ocp.CheckpointManagerOptions(
            create=True, enable_async_checkpointing=False)) as mngr:
        mngr.save(2, args=ocp.args.StandardSave(train._state_to_ckpt(state)))
    template = train.init_state(CFG)
    with ocp.CheckpointManager(tmp_path / "ck") as mngr:
        raw = mngr.restore(mngr.latest_step(), args=ocp.args.StandardRestore(train._state_to_ckpt(template)))
    got = jax.device_get(train._ckpt_to_state(raw, template))
    assert jax.tree_util.tree_structure(got) == jax.tree_util.tree_structure(ref)
    for a, b in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(ref)):
        assert a.dtype == b.dtype
        np.testing.assert_array_equal(a, b)
    assert int(got.step) == 2

    # Compact export: float32 exact, bfloat16 equal to the cast, orbax params exact.
    meta = {"normalised": True}
    d32 = checkpoint.save_model(tmp_path / "m32", ref.params, CFG.model, CFG.diffusion, meta)
    d16 = checkpoint.save_model(tmp_path / "m16", ref.params, CFG.model, CFG.diffusion, meta, dtype=jnp.bfloat16)
    dob = checkpoint.save_model(tmp_path / "mob", ref.params, CFG.model, CFG.diffusion, meta, compact=False)
    l32, lob = checkpoint.load_model(d32), checkpoint.load_model(dob)
    l16 = checkpoint.load_model(d16, dtype=None)
    jax.tree_util.tree_map(np.testing.assert_array_equal, l32.params, ref.params)
    jax.tree_util.tree_map(np.testing.assert_array_equal, lob.params, ref.params)
    jax.tree_util.tree_map(lambda a, b: np.testing.assert_array_equal(a, np.asarray(b).astype(jnp.bfloat16)),
                           l16.params, ref.params)
    assert l32.model_cfg == CFG.model and l32.normalised and l32.schedule.T == 32
    np.testing.assert_array_equal(l32.schedule.betas, diffusion.schedule_from_config(CFG.diffusion).betas)


def test_load_model_from_run_dir_uses_ema(full_run):
    out, _ = full_run
    loaded = checkpoint.load_model(out)
    assert loaded.meta["step"] == 200 and loaded.meta["use_ema"]
    exported = checkpoint.load_model(out / "model")
    jax.tree_util.tree_map(np.testing.assert_array_equal, loaded.params, exported.params)
    raw = checkpoint.latest_train_checkpoint(out)
    diff = jax.tree_util.tree_map(lambda a, b: float(np.abs(np.asarray(a) - np.asarray(b)).max()),
                                  raw["params"], raw["ema_params"])
    assert max(jax.tree_util.tree_leaves(diff)) > 0  # EMA is not the raw params


def test_load_trajectories_formats(tmp_path):
    import h5py

    d = _data(3)
    np.save(tmp_path / "a.npy", d)
    np.savez(tmp_path / "b.npz", trajectories=d)
    with h5py.File(tmp_path / "c.h5", "w") as f:
        f["hybrid_solutions"] = d
        f["global_solutions"] = d[:1]
    np.testing.assert_array_equal(train.load_trajectories(tmp_path / "a.npy"), d)
    np.testing.assert_array_equal(train.load_trajectories(tmp_path / "b.npz"), d)
    np.testing.assert_array_equal(train.load_trajectories(tmp_path / "c.h5"), d)
    assert train.load_trajectories(tmp_path / "c.h5", "all").shape == (4, H, 7)
    np.save(tmp_path / "bad.npy", d[..., :6])
    with pytest.raises(InputError, match="bad.npy"):
        train.load_trajectories(tmp_path / "bad.npy")
    with pytest.raises(InputError, match="nope"):
        train.load_trajectories(tmp_path / "c.h5", "nope")


_MULTI = textwrap.dedent("""
    import json, jax, jax.numpy as jnp, numpy as np
    from socdiff_jax import train, diffusion, model
    assert len(jax.devices()) == 8, jax.devices()
    cfg = train.TrainConfig(model=model.UNetConfig(dims=(8,), horizon=8, num_res_blocks=1),
                            diffusion=diffusion.DiffusionConfig(T=16), optimizer="sgd", lr=0.05,
                            warmup=0, batch=16, steps=3, ema_decay=None)
    rng = np.random.default_rng(0)
    data = jnp.asarray(rng.uniform(-1, 1, (32, 8, 7)), jnp.float32)
    out = {}
    for name, devs in (("one", jax.devices()[:1]), ("eight", jax.devices())):
        it = train.make_train_iteration(cfg, train.make_mesh(devs))
        state, losses = train.init_state(cfg), []
        for _ in range(3):
            state, m = it(state, data)
            losses.append(float(m["loss"]))
        out[name] = losses
        out[name + "_w"] = [np.asarray(p).ravel().tolist() for p in jax.tree_util.tree_leaves(state.params)]
    print("RESULT" + json.dumps(out))
""")


@pytest.mark.slow
def test_one_device_and_eight_devices_agree():
    env = dict(os.environ, JAX_PLATFORMS="cpu", XLA_FLAGS="--xla_force_host_platform_device_count=8")
    res = subprocess.run([sys.executable, "-c", _MULTI], env=env, capture_output=True, text=True, timeout=900)
    line = [ln for ln in res.stdout.splitlines() if ln.startswith("RESULT")]
    assert res.returncode == 0 and line, res.stderr[-3000:]
    out = json.loads(line[0][6:])
    np.testing.assert_allclose(out["eight"], out["one"], rtol=1e-5)
    # SGD (not Adam): Adam turns rounding-level gradients of GroupNorm-cancelled conv biases
    # into full-size +-lr steps, which would make parameters differ for no real reason.
    for a, b in zip(out["eight_w"], out["one_w"]):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-6)
    assert out["one"][0] != out["one"][2]
    assert any(np.any(np.asarray(a) != 0) for a in out["one_w"])
