"""Keep the solved trajectories of merged expert data as float16: SRC.h5 -> DEST.npz.

float16 (about 1e-3 rad) keeps an archive under the 16 MiB a device call may return and the 64 MiB
it may carry. Used by harvest_data.sh (on the device) and pack_local_data.sh (here).
  python benchmarks/device/pack_f16.py SRC.h5 DEST.npz [LABEL]
"""
import sys

import h5py
import numpy as np

src, dest = sys.argv[1], sys.argv[2]
label = sys.argv[3] if len(sys.argv) > 3 else "packed " + dest
with h5py.File(src) as f:
    g = np.asarray(f["global_solutions"])[np.asarray(f["global_success"], bool)]
    h = np.asarray(f["hybrid_solutions"])[np.asarray(f["hybrid_success"], bool)]
np.savez_compressed(dest, global_solutions=g.astype(np.float16), hybrid_solutions=h.astype(np.float16))
print(label + ": global", g.shape, "hybrid", h.shape)
