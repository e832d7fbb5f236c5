# Regenerates experiments/results/start_step/ (Table 2 as a figure) from the committed evaluation folders.
python experiments/start_step_figure.py --set both \
  --point "default (radian step, w = 0.1 / 12; H200 and H100)" 32 "experiments/results/ablate_h200_s22_v2_20261223/fixed:32+rad+w:0.008333" \
  --point "default (radian step, w = 0.1 / 12; H200 and H100)" 64 "experiments/results/ablate_h200_s22_v2_20261223/fixed:64+rad+w:0.008333" \
  --point "default (radian step, w = 0.1 / 12; H200 and H100)" 128 "experiments/results/ablate_h200_s22_v2_20261223/fixed:128+rad+w:0.008333" \
  --point "default (radian step, w = 0.1 / 12; H200 and H100)" 256 "experiments/results/ablate_h200_s22_v2_20261223/fixed:256+rad+w:0.008333" \
  --point "default (radian step, w = 0.1 / 12; H200 and H100)" dynamic "experiments/results/eval_h200_s20_v2_20261223/dynamic+rad~w=0.008333" \
  --point "default (radian step, w = 0.1 / 12; H200 and H100)" unguided "experiments/results/ablate_h100_s18_v2_20261222/off" \
  --point "literal (model-space step, w = 0.1; H100)" 32 "experiments/results/ablate_h100_s11_v2_20261221/fixed:32" \
  --point "literal (model-space step, w = 0.1; H100)" 64 "experiments/results/ablate_h100_s11_v2_20261221/fixed:64" \
  --point "literal (model-space step, w = 0.1; H100)" 128 "experiments/results/ablate_h100_s11_v2_20261221/fixed:128" \
  --point "literal (model-space step, w = 0.1; H100)" 256 "experiments/results/ablate_h100_s11_v2_20261221/fixed:256" \
  --point "literal (model-space step, w = 0.1; H100)" dynamic "experiments/results/eval_h100_s10_v2_20261221/dynamic" \
  --out experiments/results/start_step
