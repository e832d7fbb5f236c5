"""Collision checking: MuJoCo mesh checks (CPU and MJX) and a fast conservative sphere model."""
from socdiff_jax.check.mesh import (DEFAULT_RESOLUTION_RAD, MeshChecker, TrajectoryReport, interpolate, limit_excess,
                                    within_limits)

__all__ = ["DEFAULT_RESOLUTION_RAD", "MeshChecker", "TrajectoryReport", "interpolate", "limit_excess", "within_limits"]
from socdiff_jax.check.report import check_problem, check_problem_arrays, right_gripper_pose  # noqa: E402

__all__ += ["check_problem", "check_problem_arrays", "right_gripper_pose"]
from socdiff_jax.check.spheres_check import SphereChecker  # noqa: E402

__all__ += ["SphereChecker"]


def __getattr__(name):
    # MJX pulls in jax device setup: import it only when asked for.
    if name in ("mjx_check_batch", "mjx_check_batch_jit", "make_mjx_scene", "MjxScene"):
        from socdiff_jax.check import mjx as _mjx

        return getattr(_mjx, name)
    raise AttributeError(name)
