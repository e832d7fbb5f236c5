# Regenerates experiments/results/start_step_global/ (Table 2 on Global, as far as it is planned) from the committed
# evaluation folders. The paper's Table 2 is on Both only: its numbers are not drawn here (start_step.md lists them).
python experiments/start_step_figure.py --set global \
  --title "v2 Global: success against the guidance start step (Table 2, partial)" \
  --point "default (radian step, w = 0.1 / 12; fixed: H100, H200, H100, chunks of 8; dynamic: H200)" 32 "experiments/results/ablate_h100_s27_v2_20261224/fixed:32+rad+w:0.008333" \
  --point "default (radian step, w = 0.1 / 12; fixed: H100, H200, H100, chunks of 8; dynamic: H200)" 64 "experiments/results/ablate_h100_s27_v2_20261224/fixed:64+rad+w:0.008333" \
  --point "default (radian step, w = 0.1 / 12; fixed: H100, H200, H100, chunks of 8; dynamic: H200)" dynamic "experiments/results/eval_h200_s20_v2_20261223/dynamic+rad~w=0.008333" \
  --out experiments/results/start_step_global
