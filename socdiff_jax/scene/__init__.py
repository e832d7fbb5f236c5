"""Scenes and problems: pytrees, generators, file formats."""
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
    "Problem",
    "Scene",
    "Volume",
]
