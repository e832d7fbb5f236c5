"""plan_batch with the problems spread over several devices equals the one-device run.

Runs in a subprocess with 2 forced host (CPU) devices, since the device count is fixed when JAX
starts. Slow: it compiles the tiny planner chain twice (sharded and not).
"""
import os
import subprocess
import sys
import textwrap

import pytest

SCRIPT = textwrap.dedent(
    """
    import jax, numpy as np
    assert len(jax.local_devices()) == 2, jax.local_devices()
    sys_path = {path!r}
    import sys; sys.path.insert(0, sys_path)
    from test_planner import _spec, _cfg, T
    from tiny_model import tiny_loaded_model
    from socdiff_jax import planner
    m = tiny_loaded_model(8, T)
    specs = [_spec(0.45, 0.6), _spec(0.5, -0.5)]
    key = jax.random.PRNGKey(1)
    cfg = _cfg(w=0.5, start=T)
    ps = planner.Planner(cfg=cfg, model=m)
    probe = ps._shard_problems((np.zeros((2, 3), np.float32),), 2)[0]
    assert len(probe.sharding.device_set) == 2, probe.sharding  # the problem axis really is split
    sharded = ps.plan_batch(specs, key)
    single = planner.Planner(cfg=planner.dataclasses.replace(cfg, shard_problems=False), model=m).plan_batch(specs, key)
    for a, b in zip(sharded, single):
        np.testing.assert_allclose(a.costs, b.costs, rtol=1e-5, atol=1e-8)
        np.testing.assert_allclose(a.trajectory, b.trajectory, atol=1e-5)
        assert a.index == b.index and a.start_step == b.start_step
    print("SHARDED_OK")
    """
)


@pytest.mark.slow
def test_plan_batch_sharded_over_two_devices_equals_one_device():
    here = os.path.dirname(os.path.abspath(__file__))
    env = dict(os.environ, JAX_PLATFORMS="cpu", XLA_FLAGS="--xla_force_host_platform_device_count=2")
    out = subprocess.run([sys.executable, "-c", SCRIPT.format(path=here)], env=env, capture_output=True, text=True,
                         timeout=1500)
    assert out.returncode == 0 and "SHARDED_OK" in out.stdout, out.stdout[-2000:] + out.stderr[-4000:]
