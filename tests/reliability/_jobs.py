"""Jobs the fault tests run in a subprocess (and again in-process, uninterrupted, as the reference).

`python -m reliability._jobs train OUT` / `evaluate OUT` with tests/ on sys.path. A job sleeps
between steps (outside jit, the state is untouched) so that a SIGKILL lands mid-run.
"""
from __future__ import annotations

import os
import sys
import time

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import numpy as np

TRAIN_H = 8


def train_cfg():
    """A tiny TrainConfig: single-level U-Net, T=16, 30 steps, checkpoints every 10."""
    from socdiff_jax import diffusion, model, train

    return train.TrainConfig(
        model=model.UNetConfig(dims=(16,), horizon=TRAIN_H, num_res_blocks=1),
        diffusion=diffusion.DiffusionConfig(T=16, kind="scaled_linear"),
        optimizer="adam", lr=1e-2, warmup=5, batch=16, steps=30, ema_decay=0.9,
        log_every=5, ckpt_every=10, keep_checkpoints=5, seed=0)


def train_data(n: int = 4) -> np.ndarray:
    """n straight lines between random configurations within the limits (radians), (n, H, 7)."""
    from socdiff_jax.robot import panda

    rng = np.random.default_rng(0)
    q0, q1 = rng.uniform(panda.JOINT_LIMITS[:, 0], panda.JOINT_LIMITS[:, 1], (2, n, 1, 7))
    return (q0 + (q1 - q0) * np.linspace(0, 1, TRAIN_H)[None, :, None]).astype(np.float32)


def random_params(mcfg, key, init=None) -> dict:
    """Parameters of TemporalUNet(mcfg) with the init's names and shapes, values from numpy seeded by key.

    jax.eval_shape traces the init without running it: eager flax init of even a tiny net
    takes tens of seconds on two loaded cores. Norm scales are 1, biases 0, kernels
    N(0, 1/fan_in): an ordinary random net, a deterministic function of key.
    """
    import jax

    from socdiff_jax import model

    init = init or model.init_params
    shapes = jax.eval_shape(lambda: init(mcfg, jax.random.PRNGKey(0)))
    rng = np.random.default_rng([int(b) for b in np.asarray(key).ravel()])

    def fill(path, leaf):
        name = str(getattr(path[-1], "key", path[-1]))
        if name == "scale":
            return np.ones(leaf.shape, np.float32)
        if name == "bias":
            return np.zeros(leaf.shape, np.float32)
        fan_in = int(np.prod(leaf.shape[:-1])) or 1
        return (rng.standard_normal(leaf.shape) / np.sqrt(fan_in)).astype(np.float32)

    return jax.tree_util.tree_map_with_path(fill, shapes)


def run_train(out, step_delay: float = 0.0, stop_at_step=None):
    """train.train of train_cfg() (params initialised by random_params); step_delay s of sleep per step."""
    import jax
    import jax.numpy as jnp

    from socdiff_jax import model

    real_init = model.init_params
    model.init_params = lambda cfg, key: jax.tree_util.tree_map(jnp.asarray, random_params(cfg, key, real_init))
    try:
        return _run_train(out, step_delay, stop_at_step)
    finally:
        model.init_params = real_init


def _run_train(out, step_delay, stop_at_step=None):
    from socdiff_jax import train

    if step_delay:
        real = train.make_train_iteration

        def slow(cfg, mesh):
            it = real(cfg, mesh)

            def iteration(state, data):
                time.sleep(step_delay)
                return it(state, data)

            return iteration

        train.make_train_iteration = slow
    try:
        return train.train(train_cfg(), train_data(), out, progress=False, stop_at_step=stop_at_step)
    finally:
        if step_delay:
            train.make_train_iteration = real


class KeyedFakePlanner:
    """A planner whose trajectory is a function of (problem, key) only: the start-goal line plus
    key-seeded interior noise. Planning is instant (the real chain is tested elsewhere); what the
    fault tests exercise is evaluate's chunking, keys, files and resume."""

    trace_count = 0

    def __init__(self, delay: float = 0.0):
        self.delay = delay
        self.calls = 0

    def plan(self, spec, key):
        from socdiff_jax.planner import PlanResult

        self.calls += 1
        time.sleep(self.delay)
        bits = np.asarray(key).ravel()  # a raw uint32 PRNGKey, as evaluate passes
        rng = np.random.default_rng([int(b) for b in bits])
        H = 8
        s = np.linspace(0, 1, H)[:, None]
        w = spec.start + s * (spec.goal_q - spec.start)
        w[1:-1] += rng.normal(0, 0.02, (H - 2, 7))
        return PlanResult(trajectory=w, index=0, costs=np.array([float(rng.uniform())]), start_step=int(rng.integers(9)),
                          u_curve=np.zeros(8), u_ema_curve=np.zeros(8), success=True, num_checked=1,
                          goal_q=spec.goal_q, goal_from_ik=False, ik_ok=True,
                          timings={"ik": 0.0, "chain": 0.0, "check": 0.0, "total": 0.0}, message="fake")


def eval_specs(n: int = 6):
    """n small problems with goal configurations: the neutral start, goals turning joint 1."""
    from socdiff_jax.robot import panda
    from socdiff_jax.scene import io

    specs = []
    for i in range(n):
        goal = panda.NEUTRAL.copy()
        goal[0] += 0.2 + 0.1 * (i % 20)
        pos, quat = io.right_gripper_pose(goal)
        specs.append(io.ProblemSpec(
            scene_type=("tabletop", "cubby")[i % 2], problem_type="neutral_start", start=panda.NEUTRAL.copy(),
            goal_position=pos, goal_quat_wxyz=quat, goal_q=goal, target_volume=io.default_target_volume(pos, quat),
            cuboid_centers=np.array([[0.5, -0.4 + 0.15 * (i % 6), 0.2 + 0.01 * (i // 6 % 10)]]),
            cuboid_dims=np.full((1, 3), 0.1),
            cuboid_quats=np.array([[1.0, 0.0, 0.0, 0.0]])))
    return specs


def run_evaluate(out, delay: float = 0.0, planner=None):
    """evaluate.evaluate of eval_specs() with the keyed fake planner, chunks of 1."""
    import jax

    from socdiff_jax import evaluate as ev

    return ev.evaluate(eval_specs(), planner or KeyedFakePlanner(delay), jax.random.PRNGKey(7), out, chunk=1,
                       progress=False, meta={"set": "fault-test"})


if __name__ == "__main__":
    job, out = sys.argv[1], sys.argv[2]
    delay = float(sys.argv[3]) if len(sys.argv) > 3 else 0.0
    if job == "train":
        run_train(out, step_delay=delay)
    elif job == "evaluate":
        run_evaluate(out, delay=delay)
    else:
        raise SystemExit(f"unknown job {job!r}")
