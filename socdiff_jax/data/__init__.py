"""Expert trajectories (global and hybrid experts), sharded data generation and test sets.

The spec-level adapters live in `socdiff_jax.data.experts` (global_expert, hybrid_expert); they
are not re-exported here, where `global_expert` names the module.
"""
from socdiff_jax.data.global_expert import ExpertResult, GlobalExpertConfig, plan_global
from socdiff_jax.data.hybrid_expert import HybridExpertConfig, HybridResult, plan_hybrid

__all__ = ["ExpertResult", "GlobalExpertConfig", "HybridExpertConfig", "HybridResult", "plan_global", "plan_hybrid"]
