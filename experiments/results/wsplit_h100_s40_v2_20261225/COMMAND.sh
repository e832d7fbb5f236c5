# Regenerates experiments/results/wsplit_h100_s40_v2_20261225/halves_both/ (which half of the split chain solved, and
# the split against the default and against w / 4 on the same problems) from the committed evaluation folders.
F=experiments/results/wsplit_h100_s40_v2_20261225
${PYTHON:-python} experiments/split_halves.py "$F/dynamic+rad+w:0.008333+wsplit:0.25/both" \
  --split-label "split: w and w / 4 (H100)" \
  --ref "experiments/results/eval_h200_s20_v2_20261223/dynamic+rad~w=0.008333/both" --ref-label "w (the default; H200)" \
  --also "w / 4 (H200, H100)" "experiments/results/w_quarter_h200_s37_v2_20261225/dynamic+rad~w=0.002083/both" \
  --out "$F/halves_both"
