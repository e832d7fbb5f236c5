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
    finite = order[np.isfinite(trajs).all(axis=(1, 2))[order]]  # whole-array tests: a per-candidate loop
    limit = max_checks or len(finite)                           # cost about 6 ms at K = 500 (NOTES row 29)
    looked = finite[:limit]
    in_limits = mesh.within_limits(trajs[looked]).all(axis=-1)
    c = None
    for n, (i, ok) in enumerate(zip(looked.tolist(), in_limits.tolist()), start=1):
        if not ok:
            continue
        c = c or checker()
        if trajectory_valid(c, trajs[i], resolution_rad):
            return int(i), True, n
    return int(order[0]), False, len(looked)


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
#: The array dtypes a frame may carry (no pickle: a frame is JSON and raw array bytes).
_DTYPES = ("<f8", "<f4", "|b1", "<i8")


def _send(stream, meta: dict, arrays: dict | None = None) -> None:
    """One frame: the header's length, a JSON header (meta and each array's name, dtype and shape), the arrays'
    bytes in that order."""
    arrays = {k: np.ascontiguousarray(v) for k, v in (arrays or {}).items()}
    for k, v in arrays.items():
        if v.dtype.str not in _DTYPES:
            raise TypeError(f"select worker frame: array {k!r} has dtype {v.dtype}, not one of {_DTYPES}")
    head = json.dumps({"meta": meta, "arrays": [[k, v.dtype.str, list(v.shape)] for k, v in arrays.items()]})
    head = head.encode()
    stream.write(_HEADER.pack(len(head)))
    stream.write(head)
    for v in arrays.values():
        stream.write(memoryview(v).cast("B"))
    stream.flush()


def _read(stream, n: int) -> bytes:
    data = stream.read(n)
    if len(data) < n:
        raise EOFError("select worker: the stream ended")
    return data


def _recv(stream) -> tuple[dict, dict]:
    """One frame as (meta, {name: array}), or EOFError where the other side has gone."""
    n = _HEADER.unpack(_read(stream, _HEADER.size))[0]
    head = json.loads(_read(stream, n))
    arrays = {}
    for name, dtype, shape in head["arrays"]:
        if dtype not in _DTYPES:
            raise ValueError(f"select worker frame: dtype {dtype!r} is not one of {_DTYPES}")
        dt = np.dtype(dtype)
        size = dt.itemsize * int(np.prod(shape, dtype=np.int64))
        arrays[name] = np.frombuffer(_read(stream, size), dtype=dt).reshape(shape)
    return head["meta"], arrays


def _encode_job(args: tuple) -> tuple[dict, dict]:
    """`_select_job`'s arguments as a frame's (meta, arrays); the obstacles' numbers as JSON floats, which
    round-trip float64 exactly."""
    obstacles, simplified, trajs, cost, max_checks, resolution_rad = args
    meta = {"simplified": bool(simplified), "max_checks": int(max_checks), "resolution_rad": float(resolution_rad),
            "cuboids": [[np.asarray(c, np.float64).tolist(), np.asarray(d, np.float64).tolist(),
                         np.asarray(q, np.float64).tolist()] for c, d, q in obstacles["cuboids"]],
            "cylinders": [[np.asarray(c, np.float64).tolist(), float(r), float(h), np.asarray(q, np.float64).tolist()]
                          for c, r, h, q in obstacles["cylinders"]]}
    return meta, {"trajs": np.asarray(trajs), "cost": np.asarray(cost)}


def _decode_job(meta: dict, arrays: dict) -> tuple:
    """A frame back as `_select_job`'s arguments."""
    obstacles = {"cuboids": [tuple(np.asarray(x, np.float64) for x in cub) for cub in meta["cuboids"]],
                 "cylinders": [(np.asarray(c, np.float64), float(r), float(h), np.asarray(q, np.float64))
                               for c, r, h, q in meta["cylinders"]]}
    return (obstacles, meta["simplified"], arrays["trajs"], arrays["cost"], meta["max_checks"],
            meta["resolution_rad"])


def _serve() -> None:
    """A worker's loop: framed `_select_job` arguments on stdin, framed {"ok": answer} or {"error": traceback}
    replies on the stdout it had at start; anything else printed goes to stderr. Returns at the end of stdin."""
    reply = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)  # a stray print must not corrupt the replies
    requests = sys.stdin.buffer
    while True:
        try:
            job = _decode_job(*_recv(requests))
        except EOFError:
            return
        try:
            out = {"ok": list(_select_job(*job))}
        except Exception:  # noqa: BLE001 - the parent re-raises it with this traceback
            out = {"error": traceback.format_exc()}
        _send(reply, out)


class _Worker:
    """One worker process and its two pipes."""

    def __init__(self):
        env = dict(os.environ, JAX_PLATFORMS="cpu")  # a worker runs no JAX op; should one run, not on the GPU
        self.proc = subprocess.Popen([sys.executable, "-c", _BOOT, json.dumps(sys.path)], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, env=env)

    def run(self, args: tuple) -> dict:
        _send(self.proc.stdin, *_encode_job(args))
        return _recv(self.proc.stdout)[0]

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

        # costs as float64 (exact from float32, so the same order) so that any costs' dtype fits a frame
        args = [(mujoco_model.obstacle_arrays(scene), self.simplified, np.asarray(t, np.float64),
                 np.asarray(c, np.float64), int(max_checks), float(resolution_rad)) for scene, t, c in jobs]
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
                answers[i] = {"ok": list(_select_job(*args[i]))}
        for a in answers:
            if "error" in a:
                raise RuntimeError(f"SelectPool: a worker's check failed:\n{a['error']}")
        return [(int(i), bool(ok), int(n)) for i, ok, n in (a["ok"] for a in answers)]

    def close(self) -> None:
        """Stop the worker processes (a later `select` starts new ones)."""
        SelectPool._stop_all(self._procs)

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()
