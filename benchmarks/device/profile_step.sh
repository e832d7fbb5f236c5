# Sourced by a device call after common.sh and start_datagen.sh: profile_parts.py's trace of one guided step's
# parts at K = 500, bucket 16 (PROFILE_KERNEL, default pallas; PROFILE_PARTS, default the costs' value + gradient,
# the value and the U-Net forward in the chain's form), written to $W/bench/profile/profile_s8_<kernel>.json.
mkdir -p $W/bench/profile
PK=${PROFILE_KERNEL:-pallas}
taskset -c 0-3 timeout ${PROF_S:-110} python3 benchmarks/profile_parts.py --set $TS/global.h5 --model $MODEL \
  --kernel $PK --parts ${PROFILE_PARTS:-costs_vg,costs_value,unet_table} --out $W/bench/profile/profile_s8_$PK.json \
  --tag s8_$PK 2>&1 | grep '^{\|Error' | cut -c1-900
echo "profile $PK done at $(elapsed) s"; pack > /dev/null
