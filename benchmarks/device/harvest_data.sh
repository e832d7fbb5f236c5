# Sourced at the end of a device call: merge the shards the background generator has written so
# far (it keeps running while the machine is warm) and return the solved trajectories (compact archive).
# The compact archive (pack_solutions.py, about 1e-3 rad) keeps it far under the 16 MiB a returned file may have.
# HARVEST_NAME: the archive's name under $OUT.
HARVEST_NAME=${HARVEST_NAME:-trajectories.npz}
if [ -d /tmp/data/shards ]; then
  python3 -m socdiff_jax data merge --out /tmp/data > $W/logs/merge.log 2>&1 || tail -3 $W/logs/merge.log
  python3 benchmarks/device/pack_solutions.py /tmp/data/merged.h5 "$OUT/$HARVEST_NAME" "harvested data"
  cp /tmp/data/data_card.* $W/ 2>/dev/null; tail -c 300 /tmp/datagen.log; echo
fi
