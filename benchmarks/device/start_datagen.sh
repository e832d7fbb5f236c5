# Sourced after common.sh by a device call: run from .devcarry/src, with the expert data generator
# (seed DATAGEN_SEED, default one drawn from the clock when a fresh machine starts it, written to
# /tmp/datagen_seed and $W/logs/datagen_seed.txt: a reused seed regenerates the same problems, so the
# pool would hold duplicates; session 4 used 606, session 6 707; the planned hybrid expert; DATAGEN_WORKERS (default 12) workers on DATAGEN_CORES (default 4-15), detached so it outlives the call while the machine stays warm)
# started unless it is already running or NO_DATAGEN is set (its load slows the planner: time latency without it). Sets ROOT, TS (the test sets: data/testsets/$TS_VERSION, default v1) and MODEL (the shipped model).
ROOT=$PWD; export PYTHONPATH=$ROOT/.devcarry/src:/tmp/site
cd .devcarry/src
if [ -z "${NO_DATAGEN:-}" ] && ! ls /tmp/site/ompl > /dev/null 2>&1; then
  echo "no ompl in /tmp/site (carry .whl_ompl for calls that generate data): the data generator stays off"
  NO_DATAGEN=1
fi
if [ -z "${NO_DATAGEN:-}" ] && ! pgrep -f "data generate" > /dev/null; then
  rm -rf /tmp/data
  echo ${DATAGEN_SEED:-$(( 1000 + $(date +%s) % 900000 ))} > /tmp/datagen_seed
  setsid bash -c "JAX_PLATFORMS=cpu OMP_NUM_THREADS=1 SOCDIFF_PANDA_DIR=$SOCDIFF_PANDA_DIR taskset -c ${DATAGEN_CORES:-4-15} timeout 1700 python3 -m socdiff_jax data generate \
    --n 400000 --workers ${DATAGEN_WORKERS:-12} --per-scene 16 --shard-size 32 --out /tmp/data --seed $(cat /tmp/datagen_seed) --hybrid-expert planned --no-merge > /tmp/datagen.log 2>&1" \
    < /dev/null > /dev/null 2>&1 &
fi
TS=$ROOT/data/testsets/${TS_VERSION:-v1}; MODEL=$ROOT/socdiff_jax/assets/default_model
cp /tmp/datagen_seed $W/logs/datagen_seed.txt 2>/dev/null
