"""Re-export a trained model's weights in bfloat16 (the shipped form, half the bytes).

Usage: python3 benchmarks/device/export_bf16.py RUN_MODEL_DIR DEST_DIR
"""
import sys

import jax.numpy as jnp

from socdiff_jax import checkpoint

src, dest = sys.argv[1], sys.argv[2]
m = checkpoint.load_model(src)
checkpoint.save_model(dest, m.params, m.model_cfg, m.diffusion_cfg, dict(m.meta, weights="bfloat16"), dtype=jnp.bfloat16)
print("exported", dest)
