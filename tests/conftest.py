"""Suite-wide settings, applied before any test imports jax.

XLA:CPU compiles the planner's chain in most of the suite's slowest tests (backend compile is 60-75% of their time).
LLVM's optimisation level 0 compiles those programs about 1.6x faster and runs the tiny shapes the tests use at
about the same speed: the whole suite took 675 s instead of 795 s on the 2-core machine (session 29). The device and
the library never read this file. A caller's own XLA_FLAGS are kept; the level is added only when they name none.
"""

import os

_LEVEL = "--xla_backend_optimization_level"
_flags = os.environ.get("XLA_FLAGS", "")
if _LEVEL not in _flags:
    os.environ["XLA_FLAGS"] = f"{_flags} {_LEVEL}=0".strip()
