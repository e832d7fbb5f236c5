"""Scenes and problems: pytrees, generators, file formats."""
from socdiff_jax.scene.generate import generate_problem, generate_problems
from socdiff_jax.scene.io import (
    Box,
    ProblemSpec,
    load_problem,
    load_problem_set,
    load_trajectory,
    save_problem,
    save_problem_set,
    save_trajectory,
    scene_from_spec,
    stack_problems,
    to_problem,
)
from socdiff_jax.scene.types import (
    MAX_CUBOIDS,
    MAX_CYLINDERS,
    MAX_NEGATIVE_VOLUMES,
    PROBLEM_TYPES,
    SCENE_TYPES,
    Problem,
    Scene,
    Volume,
)

__all__ = [
    "MAX_CUBOIDS",
    "MAX_CYLINDERS",
    "MAX_NEGATIVE_VOLUMES",
    "PROBLEM_TYPES",
    "SCENE_TYPES",
    "Box",
    "Problem",
    "ProblemSpec",
    "Scene",
    "Volume",
    "generate_problem",
    "generate_problems",
    "load_problem",
    "load_problem_set",
    "load_trajectory",
    "save_problem",
    "save_problem_set",
    "save_trajectory",
    "scene_from_spec",
    "stack_problems",
    "to_problem",
]
