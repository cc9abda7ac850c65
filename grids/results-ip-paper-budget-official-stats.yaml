# RESULTS.md: is our eps a stronger attack than the paper's? eps is in the normalizer's std units, and ours
# freezes the statistics at the end of warm-up, whose random play lets the pendulum fall: the velocity stds
# are 0.67 and 1.47 there, several times their spread in balanced play. The official code never freezes
# them (running moments over all of training, mostly balanced play; std floored at 0.1 as here): at the
# end of these runs and their seeds 2-3 they are 0.33-0.41 and 0.60-0.76 (`bench/eps_frame.py RUN`), so
# its eps 0.3 moves the velocities about half as far. The methods of grids/results-ip-paper-budget.yaml
# (SAC, SAC-TIRL-BDR, SAC-TIRL-VQ and the SAC run's AED / VAED; 2e5 steps, the Table 1 presets), seed 1,
# trained with `norm_freeze: never` (rows "(norm_freeze=never, ...)") and evaluated under its protocol in
# their own final statistics.
# `tirl grid run grids/results-ip-paper-budget-official-stats.yaml --workers 2 --db results/tirl.db --root runs/grid`
name: results-ip
envs: [InvertedPendulum-v5]
defenses:
  none: {}
  bdr: {}
  vq: {}
seeds: [1]
train: {norm_freeze: never}
denoisers: [aed, vaed]
evaluate:
  attacks: [random, action-diff, min-q, robust-sarsa, pa-ad]
  threats: [gray, white]
  episodes: 50
  budget: 0.25
threads: 1
