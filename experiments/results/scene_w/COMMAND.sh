# Regenerates experiments/results/scene_w/ (success by scene type against the guidance per noise level) from the
# committed evaluation folders. Ratio = (w / 0.008333) x (256 / S).
python experiments/scene_w_figure.py --set both \
  --ref "256 steps, w = 0.1 / 12 (the default; H200)" "experiments/results/eval_h200_s20_v2_20261223/dynamic+rad~w=0.008333" \
  --point "unguided (H100)" 0 "experiments/results/ablate_h100_s18_v2_20261222/off" \
  --point "32 steps, w x1 (H200)" 0.125 "experiments/results/steps_h200_s30_v2_20261224/dynamic+rad+steps:32~w=0.008333~gamma=0.4305~epsilon_rel=0.04" \
  --point "64 steps, w x1 (H200)" 0.25 "experiments/results/steps_h200_s30_v2_20261224/dynamic+rad+steps:64~w=0.008333~gamma=0.6561~epsilon_rel=0.02" \
  --point "256 steps, w / 4 (H200, H100)" 0.25 "experiments/results/w_quarter_h200_s37_v2_20261225/dynamic+rad~w=0.002083" \
  --point "32 steps, w x4 (H100)" 0.5 "experiments/results/steps_w_h100_s35_v2_20261224/dynamic+rad+steps:32~w=0.0333~gamma=0.4305~epsilon_rel=0.04" \
  --point "32 steps, w x8 (H100)" 1 "experiments/results/steps_w_h100_s35_v2_20261224/dynamic+rad+steps:32~w=0.0667~gamma=0.4305~epsilon_rel=0.04" \
  --point "256 steps, w = 0.1 (H100)" 12 "experiments/results/ablate_h100_s18_v2_20261222/dynamic+rad" \
  --out experiments/results/scene_w
