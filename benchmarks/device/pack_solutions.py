"""Keep the solved trajectories of merged expert data in the compact archive: SRC.h5 -> DEST.npz.

The archive (`socdiff_jax.data.archive`: 1e-3 rad steps, second differences, LZMA) is about a quarter
of float16's size, so a device harvest of 25,000 trajectories (about 4.5 MB) stays far under the
16 MiB a returned file may have (session 6's float16 harvest of 23,594 was 14.9 MB). Used by
harvest_data.sh (on the device) and pack_local_data.sh (here); prep_data.py and pack_pool.py read it
(`archive.load_trajectories` also reads the older float16 files).
  python benchmarks/device/pack_solutions.py SRC.h5 DEST.npz [LABEL]
"""
import json
import sys

import h5py
import numpy as np

from socdiff_jax.data import archive

src, dest = sys.argv[1], sys.argv[2]
label = sys.argv[3] if len(sys.argv) > 3 else "packed " + dest
with h5py.File(src) as f:
    gm, hm = np.asarray(f["global_success"], bool), np.asarray(f["hybrid_success"], bool)
    g = np.asarray(f["global_solutions"])[gm]
    h = np.asarray(f["hybrid_solutions"])[hm]
    labels = None
    if "scene_type" in f:  # each trajectory's scene type, so a pool's family mix can be stated
        names = np.asarray(json.loads(f.attrs["scene_types"]))  # the codes index the file's scene_types
        st = names[np.asarray(f["scene_type"], int)]
        labels = {"scene_type": {"global_solutions": st[gm], "hybrid_solutions": st[hm]}}
archive.save(dest, {"global_solutions": g, "hybrid_solutions": h}, labels=labels)
back = archive.load(dest)
err = max(float(np.max(np.abs(back[k] - v), initial=0.0)) for k, v in (("global_solutions", g), ("hybrid_solutions", h)))
mix = ""
if labels:
    kinds, n = np.unique(np.concatenate(list(labels["scene_type"].values())), return_counts=True)
    mix = " scene types " + ", ".join(f"{k} {c}" for k, c in zip(kinds, n))
print(label + ": global", g.shape, "hybrid", h.shape, f"max error on read-back {err:.1e} rad" + mix)
