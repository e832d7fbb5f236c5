"""Join carried trajectory archives (.npz with global_solutions / hybrid_solutions) into one .npy.

Usage: python3 benchmarks/device/prep_data.py OUT.npy IN.npz [IN.npz ...]
"""
import sys

import numpy as np

parts = []
for path in sys.argv[2:]:
    with np.load(path) as z:
        for k in ("global_solutions", "hybrid_solutions"):
            if k in z.files and len(z[k]):
                parts.append(np.asarray(z[k], np.float32))
                print(path, k, z[k].shape)
data = np.concatenate(parts)
assert np.isfinite(data).all() and data.shape[1:] == (50, 7), data.shape
np.save(sys.argv[1], data)
print("training set", data.shape)
