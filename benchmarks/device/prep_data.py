"""Join carried trajectory archives into one .npy: float16 .npz files with global_solutions /
hybrid_solutions, or compact archives of `socdiff_jax.data.archive` (detected by their format key).

Usage: python3 benchmarks/device/prep_data.py OUT.npy IN.npz [IN.npz ...]
"""
import sys

import numpy as np

from socdiff_jax.data import archive

parts = []
for path in sys.argv[2:]:
    groups = archive.load_trajectories(path)
    for k in ("global_solutions", "hybrid_solutions"):
        if k in groups and len(groups[k]):
            parts.append(np.asarray(groups[k], np.float32))
            print(path, k, groups[k].shape)
data = np.concatenate(parts)
assert np.isfinite(data).all() and data.shape[1:] == (50, 7), data.shape
np.save(sys.argv[1], data)
print("training set", data.shape)
