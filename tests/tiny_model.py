"""Test helper: a random tiny U-Net as a `checkpoint.LoadedModel` (normalised space), for planner tests."""
import jax

from socdiff_jax import checkpoint, diffusion, model


def tiny_loaded_model(H: int = 8, T: int = 8, seed: int = 0) -> checkpoint.LoadedModel:
    """U-Net dims (8, 16) over H waypoints, T-step scaled-linear schedule, flax-initialised weights."""
    mcfg = model.UNetConfig(dims=(8, 16), horizon=H, groups=4, time_dim=8, num_res_blocks=1)
    dcfg = diffusion.DiffusionConfig(T=T, kind="scaled_linear")
    return checkpoint.LoadedModel(params=model.init_params(mcfg, jax.random.PRNGKey(seed)), model_cfg=mcfg,
                                  schedule=diffusion.schedule_from_config(dcfg), diffusion_cfg=dcfg,
                                  meta={"normalised": True})
