"""Multi-process (multi-host) start-up: one process per host, joined by `jax.distributed`.

Every process of a job calls `initialize()` once, before any other JAX call. The settings
come from the arguments or, where an argument is None, from the environment:

  SOCDIFF_COORDINATOR       "host:port" of process 0's coordination service (all processes
                            give the same address; process 0 listens on it)
  SOCDIFF_NUM_PROCESSES     number of processes in the job (one per host)
  SOCDIFF_PROCESS_ID        this process's rank, 0 .. num_processes-1
  SOCDIFF_LOCAL_DEVICE_IDS  optional, comma-separated local accelerator ids this process uses

With none of the first three set (or SOCDIFF_NUM_PROCESSES=1) it is a no-op and describes
the single process. After it, `jax.devices()` lists every device of every process and a
jitted function over a Mesh of them runs SPMD across the job (XLA inserts the
cross-process collectives: NCCL on GPU, gloo over TCP on CPU).
"""
from __future__ import annotations

import dataclasses
import os
from typing import Mapping, Sequence

ENV_COORDINATOR = "SOCDIFF_COORDINATOR"
ENV_NUM_PROCESSES = "SOCDIFF_NUM_PROCESSES"
ENV_PROCESS_ID = "SOCDIFF_PROCESS_ID"
ENV_LOCAL_DEVICE_IDS = "SOCDIFF_LOCAL_DEVICE_IDS"


@dataclasses.dataclass(frozen=True)
class DistributedInfo:
    """Where this process stands in the job.

    Attributes:
      process_index: this process's rank (jax.process_index()).
      process_count: processes in the job (jax.process_count()).
      local_device_count: devices this process drives (jax.local_device_count()).
      global_device_count: devices of the whole job (jax.device_count()).
    """

    process_index: int
    process_count: int
    local_device_count: int
    global_device_count: int

    @property
    def is_primary(self) -> bool:
        """True on process 0, the one that writes shared files (checkpoints, exports, reports)."""
        return self.process_index == 0


@dataclasses.dataclass(frozen=True)
class LaunchSettings:
    """Resolved multi-process settings (what `jax.distributed.initialize` receives).

    Attributes:
      coordinator: "host:port" of the coordination service.
      num_processes: processes in the job (>= 2).
      process_id: this process's rank.
      local_device_ids: local device ids to use, or None for all.
    """

    coordinator: str
    num_processes: int
    process_id: int
    local_device_ids: tuple[int, ...] | None


def _pick(value, env: Mapping[str, str], var: str, arg: str):
    """(value, name for messages): the argument when given, else the environment variable."""
    if value is not None:
        return value, f"argument {arg}"
    raw = env.get(var)
    if raw is None or raw.strip() == "":
        return None, var
    return raw.strip(), f"environment variable {var}"


def _as_int(value, where: str) -> int:
    if isinstance(value, bool):
        raise ValueError(f"{where} must be an integer, got {value!r}")
    try:
        return int(value)
    except (TypeError, ValueError):
        raise ValueError(f"{where} must be an integer, got {value!r}") from None


def resolve_settings(coordinator: str | None = None, num_processes: int | None = None,
                     process_id: int | None = None, local_device_ids: Sequence[int] | str | None = None,
                     environ: Mapping[str, str] | None = None) -> LaunchSettings | None:
    """Validated multi-process settings from arguments and SOCDIFF_* variables; None = single process.

    Raises:
      ValueError naming the argument or environment variable that is missing or inconsistent.
    """
    env = os.environ if environ is None else environ
    coord, coord_src = _pick(coordinator, env, ENV_COORDINATOR, "coordinator")
    nproc, nproc_src = _pick(num_processes, env, ENV_NUM_PROCESSES, "num_processes")
    pid, pid_src = _pick(process_id, env, ENV_PROCESS_ID, "process_id")
    ldev, ldev_src = _pick(local_device_ids, env, ENV_LOCAL_DEVICE_IDS, "local_device_ids")

    if nproc is not None:
        nproc = _as_int(nproc, nproc_src)
        if nproc < 1:
            raise ValueError(f"{nproc_src} must be >= 1, got {nproc}")
    if pid is not None:
        pid = _as_int(pid, pid_src)
        if pid < 0:
            raise ValueError(f"{pid_src} must be >= 0, got {pid}")
    if coord is not None:
        coord = str(coord)
        host, sep, port = coord.rpartition(":")
        if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise ValueError(f"{coord_src} must be 'host:port' with a port in 1..65535, got {coord!r}")
    if ldev is not None:
        items = ldev.split(",") if isinstance(ldev, str) else list(ldev)
        ldev = tuple(_as_int(v, ldev_src) for v in items if not (isinstance(v, str) and not v.strip()))
        if not ldev or min(ldev) < 0 or len(set(ldev)) != len(ldev):
            raise ValueError(f"{ldev_src} must list distinct non-negative device ids, got {ldev!r}")

    if coord is None and nproc is None and pid is None:
        return None  # nothing asked for: a plain single-process run
    if nproc == 1:
        if pid not in (None, 0):
            raise ValueError(f"{pid_src}={pid} but {nproc_src}=1: the only process is 0")
        return None  # a one-process job needs no coordination service
    missing = [src for v, src in ((coord, coord_src), (nproc, nproc_src), (pid, pid_src)) if v is None]
    if missing:
        given = [src for v, src in ((coord, coord_src), (nproc, nproc_src), (pid, pid_src)) if v is not None]
        raise ValueError(f"multi-process launch: {', '.join(given)} set but {', '.join(missing)} not set; "
                         f"set all of {ENV_COORDINATOR}, {ENV_NUM_PROCESSES}, {ENV_PROCESS_ID} (or none)")
    if pid >= nproc:
        raise ValueError(f"{pid_src}={pid} out of range for {nproc_src}={nproc} (want 0..{nproc - 1})")
    return LaunchSettings(coordinator=coord, num_processes=nproc, process_id=pid, local_device_ids=ldev)


def set_cpu_collectives(implementation: str = "gloo") -> str | None:
    """Make CPU cross-process collectives available (gloo over TCP) unless one is already chosen.

    jax 0.10.2 and 0.11.2 have `jax_cpu_collectives_implementation` (gloo by default);
    older releases had it default to None, or a boolean `jax_cpu_enable_gloo_collectives`.
    Without it a CPU computation across processes fails at run time. An explicit choice
    (e.g. JAX_CPU_COLLECTIVES_IMPLEMENTATION=mpi) is kept. Returns the implementation in force.
    """
    import jax

    try:
        current = jax.config.jax_cpu_collectives_implementation
    except AttributeError:
        try:
            jax.config.update("jax_cpu_enable_gloo_collectives", True)
        except (AttributeError, KeyError, ValueError):
            return None
        return "gloo"
    if current is None:
        jax.config.update("jax_cpu_collectives_implementation", implementation)
        current = implementation
    return current


def info() -> DistributedInfo:
    """DistributedInfo of this process (starts the JAX backend if it is not yet running)."""
    import jax

    return DistributedInfo(process_index=jax.process_index(), process_count=jax.process_count(),
                           local_device_count=jax.local_device_count(), global_device_count=jax.device_count())


def initialize(coordinator: str | None = None, num_processes: int | None = None, process_id: int | None = None,
               local_device_ids: Sequence[int] | str | None = None, *,
               timeout_s: int = 300) -> DistributedInfo:
    """Join the multi-process job described by the arguments / SOCDIFF_* variables (no-op if none).

    Args:
      coordinator: "host:port" of process 0 (SOCDIFF_COORDINATOR).
      num_processes: processes in the job (SOCDIFF_NUM_PROCESSES).
      process_id: this process's rank (SOCDIFF_PROCESS_ID).
      local_device_ids: local device ids this process uses (SOCDIFF_LOCAL_DEVICE_IDS); None = all.
      timeout_s: how long to wait for every process to join before failing.
    Returns:
      DistributedInfo after joining.
    Raises:
      ValueError: missing or inconsistent settings (the message names the variable).
      RuntimeError: JAX already ran a computation in this process, or it joined another job.
    """
    settings = resolve_settings(coordinator, num_processes, process_id, local_device_ids)
    import jax

    if settings is None:
        return info()
    if jax.distributed.is_initialized():
        # jax.process_count() / process_index() tell the job already joined (backend started)
        have = (jax.process_count(), jax.process_index())
        if have != (settings.num_processes, settings.process_id):
            raise RuntimeError(f"jax.distributed already initialised as process {have[1]} of {have[0]}; "
                               f"cannot join as {settings.process_id} of {settings.num_processes}")
        return info()
    set_cpu_collectives()
    kwargs = {}
    if settings.local_device_ids is not None:
        kwargs["local_device_ids"] = list(settings.local_device_ids)
    try:
        jax.distributed.initialize(
            coordinator_address=settings.coordinator, num_processes=settings.num_processes,
            process_id=settings.process_id, initialization_timeout=int(timeout_s),
            # All three settings are explicit: don't let SLURM / MPI / cloud detection override them.
            cluster_detection_method="deactivate", **kwargs)
    except RuntimeError as exc:
        # JAX's message (backend already started, join timed out) plus which job we tried to join
        raise RuntimeError(f"socdiff_jax.distributed.initialize (process {settings.process_id} of "
                           f"{settings.num_processes}, coordinator {settings.coordinator}): {exc}") from exc
    got = info()
    assert got.process_count == settings.num_processes and got.process_index == settings.process_id, got
    return got
