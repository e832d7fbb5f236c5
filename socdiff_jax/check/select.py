"""The planner's final check: the first mesh-valid candidate in ascending cost order, in this process or in a
pool of worker processes (one problem a job) for a batch's P problems.

`select_candidate` is the selection itself; `SelectPool` runs it for several problems at once in worker
processes, each with its own MuJoCo model of its problem's scene. The verdict loop is mostly Python around a few
microseconds of MuJoCo's C code a configuration, so host threads serialise on the GIL (NOTES row 26); processes
do not. A pool computes what the planner's own loop computes (the same checker, candidates, order and test), so
its answers are the same (tested).
"""
from __future__ import annotations

import json
import os
import pickle
import queue
import struct
import subprocess
import sys
import threading
import traceback
import warnings
import weakref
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


def _select_job(obstacles: dict, simplified: bool, trajs: np.ndarray, cost: np.ndarray, max_checks: int,
                resolution_rad: float) -> tuple[int, bool, int]:
    """One problem's selection in a worker, its checker built there from the scene's obstacle arrays."""
    made: list = []

    def checker():
        if not made:
            made.append(mesh.MeshChecker(obstacles=obstacles, simplified=simplified))
        return made[0]

    return select_candidate(checker, trajs, cost, max_checks=max_checks, resolution_rad=resolution_rad)


# A worker is `python -c _BOOT sys_path_json`: the parent's import path, then `_serve`. Nothing of the parent's
# main module is imported (multiprocessing's spawn and forkserver import it, so an unguarded script reran itself).
_BOOT = "import json, sys; sys.path[:] = json.loads(sys.argv[1]); from socdiff_jax.check.select import _serve; _serve()"
_HEADER = struct.Struct("<Q")


def _send(stream, obj) -> None:
    data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    stream.write(_HEADER.pack(len(data)))
    stream.write(data)
    stream.flush()


def _recv(stream):
    """One framed object, or EOFError where the other side has gone."""
    head = stream.read(_HEADER.size)
    if len(head) < _HEADER.size:
        raise EOFError("select worker: the stream ended")
    n = _HEADER.unpack(head)[0]
    data = stream.read(n)
    if len(data) < n:
        raise EOFError("select worker: the stream ended mid-frame")
    return pickle.loads(data)


def _serve() -> None:
    """A worker's loop: framed `_select_job` arguments on stdin, framed ("ok", answer) or ("error", text) on the
    stdout it had at start; anything else printed goes to stderr. Returns at the end of stdin."""
    reply = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)  # a stray print must not corrupt the replies
    requests = sys.stdin.buffer
    while True:
        try:
            args = _recv(requests)
        except EOFError:
            return
        try:
            out = ("ok", _select_job(*args))
        except Exception:  # noqa: BLE001 - the parent re-raises it with this traceback
            out = ("error", traceback.format_exc())
        _send(reply, out)


class _Worker:
    """One worker process and its two pipes."""

    def __init__(self):
        env = dict(os.environ, JAX_PLATFORMS="cpu")  # a worker runs no JAX op; should one run, not on the GPU
        self.proc = subprocess.Popen([sys.executable, "-c", _BOOT, json.dumps(sys.path)], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, env=env)

    def run(self, args):
        _send(self.proc.stdin, args)
        return _recv(self.proc.stdout)

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self) -> None:
        try:
            self.proc.stdin.close()  # the worker's loop returns at the end of stdin
        except OSError:
            pass
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self.proc.stdout.close()


class SelectPool:
    """`select_candidate` for several problems at once, one problem a job, in `workers` worker processes.

    The processes start on the first `select` (about a second each: Python, numpy, MuJoCo) and stay until
    `close()` (or the interpreter's exit). A job ships the scene's obstacle arrays and the (K, H, 7)
    candidates (1.4 MB at K = 500, H = 50) through a pipe and builds the scene's MuJoCo model in the worker;
    each worker takes the next job when it is done with one. If a worker dies, `select` warns and runs its
    unanswered jobs here, so an answer is never lost, and the next `select` starts a new one.

    Workers are plain `python -c` processes that import only this module (not multiprocessing's spawn), so a
    script needs no `if __name__ == "__main__":` guard to use them. `fallbacks` counts the jobs of the last
    `select` that were checked in this process.
    """

    def __init__(self, workers: int, *, simplified: bool = False):
        if int(workers) < 1:
            raise ValueError(f"SelectPool: workers must be >= 1, got {workers}")
        self.workers = int(workers)
        self.simplified = bool(simplified)
        self.fallbacks = 0
        self._procs: list[_Worker] = []
        self._finalizer = weakref.finalize(self, SelectPool._stop_all, self._procs)

    @staticmethod
    def _stop_all(procs: list) -> None:
        for w in procs:
            w.stop()
        procs.clear()

    def _ready(self) -> list[_Worker]:
        """The live workers, dead ones replaced."""
        for i, w in enumerate(self._procs):
            if not w.alive():
                w.stop()
                self._procs[i] = _Worker()
        while len(self._procs) < self.workers:
            self._procs.append(_Worker())
        return self._procs

    def select(self, jobs: Sequence[tuple[object, np.ndarray, np.ndarray]], *, max_checks: int = 0,
               resolution_rad: float = mesh.DEFAULT_RESOLUTION_RAD) -> list[tuple[int, bool, int]]:
        """[(scene, (K, H, 7) candidates, (K,) costs), ...] -> [select_candidate's answer, ...] in job order."""
        from socdiff_jax.check import mujoco_model

        args = [(mujoco_model.obstacle_arrays(scene), self.simplified, np.asarray(t, np.float64), np.asarray(c),
                 int(max_checks), float(resolution_rad)) for scene, t, c in jobs]
        answers: list = [None] * len(args)
        pending = queue.SimpleQueue()
        for i in range(len(args)):
            pending.put(i)
        lost: list[str] = []

        def drive(worker: _Worker) -> None:  # one thread a worker: it waits on the pipe, not on the GIL
            while True:
                try:
                    i = pending.get_nowait()
                except queue.Empty:
                    return
                try:
                    answers[i] = worker.run(args[i])
                except (EOFError, OSError) as exc:  # the worker died: its job and the rest go to the others
                    pending.put(i)
                    lost.append(f"{exc} (exit code {worker.proc.poll()})")
                    return

        threads = [threading.Thread(target=drive, args=(w,), daemon=True) for w in self._ready()[:len(args)]]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        todo = [i for i, a in enumerate(answers) if a is None]
        self.fallbacks = len(todo)
        if todo:
            warnings.warn(f"SelectPool: {len(lost)} worker(s) died ({'; '.join(lost)}); checking {len(todo)} of "
                          f"{len(args)} jobs in this process", RuntimeWarning, stacklevel=2)
            for i in todo:
                answers[i] = ("ok", _select_job(*args[i]))
        for kind, value in answers:
            if kind == "error":
                raise RuntimeError(f"SelectPool: a worker's check failed:\n{value}")
        return [tuple(value) for _, value in answers]

    def close(self) -> None:
        """Stop the worker processes (a later `select` starts new ones)."""
        SelectPool._stop_all(self._procs)

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()
