"""socdiff_jax: Sum-of-Costs Diffusion with Dynamic Guidance for motion planning, in JAX.

The package is laid out as the pipeline: robot -> scene -> check -> costs -> data -> model /
diffusion -> train -> guidance -> planner -> evaluate -> cli. The public API is re-exported
here lazily (importing `socdiff_jax` stays cheap; the stage is imported on first use):

    from socdiff_jax import Planner, load_problem
    plan = Planner().plan(load_problem("examples/cubby_task_oriented.json"), jax.random.key(0))
"""
from __future__ import annotations

import importlib

__version__ = "0.1.0"

#: public name -> module that defines it (no name equal to a submodule's: `socdiff_jax.train`
#: and `socdiff_jax.evaluate` stay modules; call `train.train`, `evaluate.evaluate`)
_EXPORTS = {
    # robot
    "Robot": "socdiff_jax.robot.kinematics",
    "load_robot": "socdiff_jax.robot.kinematics",
    "forward_kinematics": "socdiff_jax.robot.kinematics",
    "link_boxes": "socdiff_jax.robot.geometry",
    "solve_ik": "socdiff_jax.robot.ik",
    # scene
    "Scene": "socdiff_jax.scene.types",
    "Problem": "socdiff_jax.scene.types",
    "ProblemSpec": "socdiff_jax.scene.io",
    "load_problem": "socdiff_jax.scene.io",
    "save_problem": "socdiff_jax.scene.io",
    "load_problem_set": "socdiff_jax.scene.io",
    "load_trajectory": "socdiff_jax.scene.io",
    "save_trajectory": "socdiff_jax.scene.io",
    "to_problem": "socdiff_jax.scene.io",
    "generate_problem": "socdiff_jax.scene.generate",
    "generate_problems_per_scene": "socdiff_jax.scene.generate",
    # check
    "MeshChecker": "socdiff_jax.check",
    "SphereChecker": "socdiff_jax.check",
    "check_problem": "socdiff_jax.check",
    # costs
    "CostConfig": "socdiff_jax.costs",
    "obstacle_aabbs": "socdiff_jax.costs",
    "sum_of_costs": "socdiff_jax.costs",
    "all_costs": "socdiff_jax.costs",
    # model, diffusion, training
    "UNetConfig": "socdiff_jax.model",
    "make_schedule": "socdiff_jax.diffusion",
    "TrainConfig": "socdiff_jax.train",
    "load_model": "socdiff_jax.checkpoint",
    # planner
    "GuidanceConfig": "socdiff_jax.guidance",
    "sample_chain": "socdiff_jax.guidance",
    "Planner": "socdiff_jax.planner",
    "PlannerConfig": "socdiff_jax.planner",
    "PlanResult": "socdiff_jax.planner",
    # baselines
    "ChompConfig": "socdiff_jax.chomp",
    "ChompPlanner": "socdiff_jax.chomp",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        value = getattr(importlib.import_module(_EXPORTS[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'socdiff_jax' has no attribute {name!r}")


def __dir__():
    return sorted(list(globals()) + __all__)
