# Regenerates experiments/results/start_overlap/ (CPU, about 4 minutes) from committed evaluation folders.
set -e
R=experiments/results
DEF="$R/eval_h200_s20_v2_20261223/dynamic+rad~w=0.008333"
# the default on every scored problem, paired with unguided diffusion (Both, 994) and CHOMP (all three sets)
python experiments/start_overlap.py "$DEF" --all-starts --against "unguided=$R/ablate_h100_s18_v2_20261222/off" \
  --against "CHOMP=$R/chomp_baseline_v2_full/chomp" --json $R/start_overlap/default_all_starts.json
# the re-planned failures' trajectories: the overlap at waypoints 0 and 1, joined with their mesh clearances
python experiments/start_overlap.py "$R/eval_h200_s20_v2_20261223/replans_s24/dynamic+rad~w=0.008333" \
  --first-segment $R/eval_h200_s20_v2_20261223/first_segment/first_segment.json --json $R/start_overlap/replans_first_segment.json
