"""socdiff_jax: Sum-of-Costs Diffusion with Dynamic Guidance for motion planning."""
__version__ = "0.1.0"
