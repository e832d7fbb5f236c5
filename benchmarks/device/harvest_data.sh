# Sourced at the end of a device call: merge the shards the background generator has written so
# far (it keeps running while the machine is warm) and return the solved trajectories as float16.
# float16 (about 1e-3 rad) keeps the archive under the 16 MiB a returned file may have.
# HARVEST_NAME: the archive's name under $OUT (exported: the Python below reads it).
export HARVEST_NAME=${HARVEST_NAME:-trajectories_s3_f16.npz}
if [ -d /tmp/data/shards ]; then
  python3 -m socdiff_jax data merge --out /tmp/data > $W/logs/merge.log 2>&1 || tail -3 $W/logs/merge.log
  python3 - <<'PY'
import h5py, numpy as np, os
with h5py.File("/tmp/data/merged.h5") as f:
    g = np.asarray(f["global_solutions"])[np.asarray(f["global_success"], bool)]
    h = np.asarray(f["hybrid_solutions"])[np.asarray(f["hybrid_success"], bool)]
print("harvested data: global", g.shape, "hybrid", h.shape)
np.savez_compressed(os.environ["OUT"] + "/" + os.environ.get("HARVEST_NAME", "trajectories_s3_f16.npz"), global_solutions=g.astype(np.float16),
                    hybrid_solutions=h.astype(np.float16))
PY
  cp /tmp/data/data_card.* $W/ 2>/dev/null; tail -c 300 /tmp/datagen.log; echo
fi
