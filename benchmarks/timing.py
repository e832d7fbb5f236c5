"""The one timer the benchmarks share: the first call apart, then the median of timed repeats.

Every benchmark script here imports it (`from timing import time_calls`; a script's own folder is
first on `sys.path`), so their warm-up and CPU-time rules are the same and stated once:

- `fn()` must block until its result is ready (`jax.block_until_ready` inside it).
- The first `warmup` calls are not in the statistics; the first of them (for a jitted function, the
  compile and a first run) is timed apart as `first_s`.
- Then `repeats` calls are timed on the wall clock (`time.perf_counter`) and on this process's CPU
  clock (`time.process_time`, all threads), and their medians and minimum are returned.
"""
from __future__ import annotations

import dataclasses
import math
import statistics
import time
from typing import Callable


@dataclasses.dataclass(frozen=True)
class Timing:
    """Seconds of one function's calls."""

    first_s: float  #: the first warm-up call (compile included); nan when warmup = 0
    median_s: float  #: median wall seconds of the timed calls
    min_s: float  #: fastest timed call
    cpu_median_s: float  #: median CPU seconds of this process over the timed calls
    repeats: int  #: timed calls

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


def time_calls(fn: Callable[[], object], repeats: int, *, warmup: int = 1) -> Timing:
    """Time `fn()`: `warmup` untimed calls (the first one's duration kept), then `repeats` timed ones."""
    if repeats < 1:
        raise ValueError(f"repeats must be at least 1, got {repeats}")
    if warmup < 0:
        raise ValueError(f"warmup must be at least 0, got {warmup}")
    first = math.nan
    for i in range(warmup):
        t0 = time.perf_counter()
        fn()
        if i == 0:
            first = time.perf_counter() - t0
    wall, cpu = [], []
    for _ in range(repeats):
        c0, t0 = time.process_time(), time.perf_counter()
        fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return Timing(first_s=first, median_s=float(statistics.median(wall)), min_s=float(min(wall)),
                  cpu_median_s=float(statistics.median(cpu)), repeats=repeats)


__all__ = ["Timing", "time_calls"]
