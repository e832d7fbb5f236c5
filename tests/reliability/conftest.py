"""Shared fixtures of the reliability suite: a valid problem, a tiny saved model, an in-process CLI runner.

Every CLI test runs `socdiff_jax.cli.main` in-process: an InputError becomes exit 3 there, and
any other exception escapes `main` and fails the test, which is exactly "never a traceback".
"""
from __future__ import annotations

import contextlib
import io as _io
import json
import os
import pathlib

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import numpy as np
import pytest

from ._jobs import random_params

REPO = pathlib.Path(__file__).resolve().parents[2]
EXAMPLE = REPO / "examples" / "tabletop_task_oriented.json"

#: The tiny network of tests/test_planner.py: K=4, H=8, T=8 compile in seconds on CPU.
TINY_DIMS, TINY_T, TINY_H = (8, 16), 8, 8


def run_cli(argv) -> tuple[int, str, str]:
    """(exit code, stdout, stderr) of `socdiff ARGV`, run in this process."""
    from socdiff_jax import cli

    out, err = _io.StringIO(), _io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = cli.main([str(a) for a in argv])
        except SystemExit as exc:  # argparse usage errors
            rc = exc.code if isinstance(exc.code, int) else 2
    return rc, out.getvalue(), err.getvalue()


def write_json(path, obj) -> pathlib.Path:
    path = pathlib.Path(path)
    path.write_text(json.dumps(obj))
    return path


@pytest.fixture()
def problem_dict() -> dict:
    """A fresh copy of the shipped tabletop example (it has a goal pose and a goal q)."""
    return json.loads(EXAMPLE.read_text())


def straight_line(start, goal, H: int = TINY_H) -> np.ndarray:
    """(H, 7) linear joint-space trajectory."""
    s = np.linspace(0.0, 1.0, H)[:, None]
    return np.asarray(start, float) + s * (np.asarray(goal, float) - np.asarray(start, float))


@pytest.fixture()
def trajectory_file(tmp_path, problem_dict) -> pathlib.Path:
    """A valid socdiff.trajectory/1 file from the example's start to its goal q."""
    w = straight_line(problem_dict["start"], problem_dict["goal"]["q"])
    return write_json(tmp_path / "traj.json", {"format": "socdiff.trajectory/1", "waypoints": w.tolist()})


def tiny_model(seed: int = 0):
    """checkpoint.LoadedModel of a random tiny U-Net (normalised space)."""
    import jax
    import jax.numpy as jnp

    from socdiff_jax import checkpoint, diffusion, model

    mcfg = model.UNetConfig(dims=TINY_DIMS, horizon=TINY_H, groups=4, time_dim=8, num_res_blocks=1)
    dcfg = diffusion.DiffusionConfig(T=TINY_T, kind="scaled_linear")
    params = jax.tree_util.tree_map(jnp.asarray, random_params(mcfg, jax.random.PRNGKey(seed)))
    return checkpoint.LoadedModel(params=params, model_cfg=mcfg, schedule=diffusion.schedule_from_config(dcfg),
                                  diffusion_cfg=dcfg, meta={"normalised": True})


@pytest.fixture(scope="session")
def tiny_model_dir(tmp_path_factory) -> pathlib.Path:
    """A compact export (config.json + params.npz) of the tiny random U-Net."""
    from socdiff_jax import checkpoint

    m = tiny_model()
    out = tmp_path_factory.mktemp("tiny_model")
    checkpoint.save_model(out, m.params, m.model_cfg, m.diffusion_cfg, {"normalised": True})
    return out


def planner_config(K: int = 4, H: int = TINY_H, **guidance_kw):
    """PlannerConfig of the tiny tests: K samples, H waypoints, x0 clipped to the joint box."""
    from socdiff_jax import guidance, planner

    return planner.PlannerConfig(guidance=guidance.GuidanceConfig(K=K, clip_x0=True, **guidance_kw), horizon=H,
                                 ik_seeds=16)


def simple_spec(box_x: float = 0.45, goal_offset: float = 0.6):
    """The tests/test_planner.py problem: neutral start, goal q = neutral + offset on joint 1, one box."""
    from socdiff_jax.robot import panda
    from socdiff_jax.scene import io

    goal = panda.NEUTRAL.copy()
    goal[0] += goal_offset
    pos, quat = io.right_gripper_pose(goal)
    return io.ProblemSpec(
        scene_type="tabletop", problem_type="neutral_start", start=panda.NEUTRAL.copy(), goal_position=pos,
        goal_quat_wxyz=quat, goal_q=goal, target_volume=io.default_target_volume(pos, quat),
        cuboid_centers=np.array([[box_x, 0.3, 0.45]]), cuboid_dims=np.full((1, 3), 0.15),
        cuboid_quats=np.array([[1.0, 0.0, 0.0, 0.0]]))
