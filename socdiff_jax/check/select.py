"""The planner's final check: the first mesh-valid candidate in ascending cost order, in this process or in a
pool of worker processes (one problem a job) for a batch's P problems.

`select_candidate` is the selection itself; `SelectPool` runs it for several problems at once in spawned worker
processes, each with its own MuJoCo model of its problem's scene. The verdict loop is mostly Python around a few
microseconds of MuJoCo's C code a configuration, so host threads serialise on the GIL (NOTES row 26); processes
do not. A pool computes what the planner's own loop computes (the same checker, candidates, order and test), so
its answers are the same (tested).
"""
from __future__ import annotations

import concurrent.futures
import multiprocessing
import os
import sys
import warnings
from collections.abc import Callable, Sequence

import numpy as np

from socdiff_jax.check import mesh


def trajectory_valid(checker, waypoints: np.ndarray, resolution_rad: float) -> bool:
    """checker.check_trajectory(...).valid; MeshChecker.trajectory_valid gives the same verdict and returns at
    the first collision (a coarse pass first: a problem with no valid candidate checks all K of them, so its
    check took 1-2.5 s on the H200's host, session 30). A checker_factory's checker needs only check_trajectory."""
    fast = getattr(checker, "trajectory_valid", None)
    if fast is not None:
        return bool(fast(waypoints, resolution_rad=resolution_rad))
    return bool(checker.check_trajectory(waypoints, resolution_rad=resolution_rad).valid)


def select_candidate(checker: Callable[[], object], trajs: np.ndarray, cost: np.ndarray, *, max_checks: int = 0,
                     resolution_rad: float = mesh.DEFAULT_RESOLUTION_RAD) -> tuple[int, bool, int]:
    """(K, H, 7) candidates, (K,) costs -> (index, success, number checked): the first candidate, in ascending
    cost order (stable; non-finite costs last, non-finite trajectories skipped), whose waypoints lie within the
    joint limits and whose densified path passes the mesh check. Without one, (the lowest-cost index, False,
    the number looked at). At most `max_checks` candidates are looked at (0: all).

    checker: a zero-argument callable giving the scene's checker, called only when a candidate needs the mesh
    test (a waypoint outside the limits fails that test anyway, so those are skipped without a model).
    """
    trajs, cost = np.asarray(trajs), np.asarray(cost)
    if trajs.ndim != 3 or cost.shape != trajs.shape[:1]:
        raise ValueError(f"select_candidate: trajs must be (K, H, 7) and cost (K,), got {trajs.shape}, {cost.shape}")
    order = np.argsort(np.where(np.isfinite(cost), cost, np.inf), kind="stable")
    finite = [i for i in order if np.all(np.isfinite(trajs[i]))]
    limit = max_checks or len(finite)
    in_limits = {int(i): bool(np.all(mesh.within_limits(trajs[i]))) for i in finite[:limit]}
    c = None
    for n, i in enumerate(finite[:limit], start=1):
        if not in_limits[int(i)]:
            continue
        c = c or checker()
        if trajectory_valid(c, trajs[i], resolution_rad):
            return int(i), True, n
    return int(order[0]), False, min(limit, len(finite))


def _worker_init() -> None:
    # a worker checks meshes only and runs no JAX op; should one ever run, it must not claim the accelerator
    # (importing this module imported jax through socdiff_jax.robot's package, which read the environment)
    os.environ["JAX_PLATFORMS"] = "cpu"
    if "jax" in sys.modules:
        sys.modules["jax"].config.update("jax_platforms", "cpu")


def _select_job(obstacles: dict, simplified: bool, trajs: np.ndarray, cost: np.ndarray, max_checks: int,
                resolution_rad: float) -> tuple[int, bool, int]:
    """One problem's selection in a worker, its checker built there from the scene's obstacle arrays."""
    made: list = []

    def checker():
        if not made:
            made.append(mesh.MeshChecker(obstacles=obstacles, simplified=simplified))
        return made[0]

    return select_candidate(checker, trajs, cost, max_checks=max_checks, resolution_rad=resolution_rad)


class SelectPool:
    """`select_candidate` for several problems at once, one problem a job, in `workers` spawned processes.

    The processes start on the first `select` (about a second each: Python, numpy, MuJoCo) and stay until
    `close()` (or the interpreter's exit). A job ships the scene's obstacle arrays and the (K, H, 7)
    candidates (1.4 MB at K = 500, H = 50) and builds the scene's MuJoCo model in the worker. If the pool
    breaks (a worker killed), `select` warns and runs the remaining jobs here, so an answer is never lost.

    Spawned workers import the parent's main module first, as any multiprocessing code's do: a script that
    plans with check workers keeps its work under `if __name__ == "__main__":` (the `socdiff` commands, the
    benchmarks and notebooks need nothing). An unguarded script's workers die on start, and its batches are
    checked here after the warning.
    """

    def __init__(self, workers: int, *, simplified: bool = False):
        if int(workers) < 1:
            raise ValueError(f"SelectPool: workers must be >= 1, got {workers}")
        self.workers = int(workers)
        self.simplified = bool(simplified)
        self._executor: concurrent.futures.ProcessPoolExecutor | None = None

    def _pool(self) -> concurrent.futures.ProcessPoolExecutor:
        if self._executor is None:
            # spawn, not fork: the parent runs JAX's threads, which a fork would copy mid-state
            self._executor = concurrent.futures.ProcessPoolExecutor(
                self.workers, mp_context=multiprocessing.get_context("spawn"), initializer=_worker_init)
        return self._executor

    def select(self, jobs: Sequence[tuple[object, np.ndarray, np.ndarray]], *, max_checks: int = 0,
               resolution_rad: float = mesh.DEFAULT_RESOLUTION_RAD) -> list[tuple[int, bool, int]]:
        """[(scene, (K, H, 7) candidates, (K,) costs), ...] -> [select_candidate's answer, ...] in job order."""
        from socdiff_jax.check import mujoco_model

        args = [(mujoco_model.obstacle_arrays(scene), self.simplified, np.asarray(t, np.float64), np.asarray(c),
                 int(max_checks), float(resolution_rad)) for scene, t, c in jobs]
        try:
            futures = [self._pool().submit(_select_job, *a) for a in args]
            return [f.result() for f in futures]
        except concurrent.futures.process.BrokenProcessPool as exc:
            warnings.warn(f"SelectPool: the worker pool broke ({exc}); checking this batch in this process. "
                          "(A script that starts check workers must keep its work under "
                          "`if __name__ == '__main__':`, or the spawned workers rerun it and die.)",
                          RuntimeWarning, stacklevel=2)
            self.close()
            return [_select_job(*a) for a in args]

    def close(self) -> None:
        """Stop the worker processes (a later `select` starts new ones)."""
        if self._executor is not None:
            self._executor.shutdown(wait=True, cancel_futures=True)
            self._executor = None

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()
