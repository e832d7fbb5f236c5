# Regenerates this folder (session 24).
python experiments/data_size_full.py \
  --pair experiments/results/paired_shipped_vs_pool_s7 12367 105912 v1 \
  --pair experiments/results/paired_pool106k_vs_all214k_s24 105912 213774 v2 \
  --note "shipped_12k (sessions 3-6) stopped at 1,680 of the recipe's 2,500 steps (its time limit); pool_106k (ship_pool, the shipped default since session 7) and all_214k ran all 2,500 (experiments/results/training/)." \
  --note "The data are not nested: the 105,912-trajectory pool and the 213,774 archived trajectories are disjoint and come from different generator versions (the pool holds 52,740 from the first, simple hybrid expert; the archive only the planned hybrid expert's)." \
  --note "The v1 pair (H200 and H100 folders of sessions 5 and 7) and the v2 pair (H200, sessions 20-24) are different problems and different planner settings (v1: the literal reading, w = 0.1; v2: the default, dynamic+rad at w = 0.1 / 12), so only the segments are comparisons, not the line through them." \
  --out experiments/results/data_size_full
