# RESULTS.md: a second seed of grids/results-ip-paper-budget-official-stats.yaml, the official code's
# never-frozen normalizer statistics: SAC, SAC-TIRL-BDR, SAC-TIRL-VQ and the SAC run's AED / VAED at 2e5 steps
# (the Table 1 presets), seed 2, under the protocol of grids/results-ip-paper-budget.yaml (the rows pool with
# seed 1's).
# `tirl grid run grids/results-ip-paper-budget-official-stats-s2.yaml --workers 2 --db results/tirl.db --root runs/grid`
name: results-ip
envs: [InvertedPendulum-v5]
defenses:
  none: {}
  bdr: {}
  vq: {}
seeds: [2]
train: {norm_freeze: never}
denoisers: [aed, vaed]
evaluate:
  attacks: [random, action-diff, min-q, robust-sarsa, pa-ad]
  threats: [gray, white]
  episodes: 50
  budget: 0.25
threads: 1
