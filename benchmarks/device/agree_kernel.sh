# Sourced after start_datagen.sh: once per warm machine, benchmarks/kernel_agreement.py (w = 0, both cost
# kernels in one process) on 2 global problems; /tmp/kernel_choice gets pallas if the kernels agree, else xla.
if [ ! -f /tmp/kernel_choice ]; then
  taskset -c 0-3 timeout ${AGREE_S:-200} python3 benchmarks/kernel_agreement.py --set $TS/global.h5 --model $MODEL \
    --n 2 --kernels xla,pallas --out $W/bench/kernel_agreement.json > $W/logs/agree.log 2>&1; tail -c 1200 $W/logs/agree.log
  python3 -c "import json,sys; sys.exit(0 if json.load(open('$W/bench/kernel_agreement.json'))['agree'] else 1)" \
    && echo pallas > /tmp/kernel_choice || echo xla > /tmp/kernel_choice
  echo "agreement done at $(elapsed) s"; pack > /dev/null
fi
