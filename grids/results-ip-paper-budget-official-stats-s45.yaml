# RESULTS.md: seeds 4 and 5 of grids/results-ip-paper-budget-official-stats.yaml, the official code's
# never-frozen normalizer statistics: SAC, SAC-TIRL-BDR and the SAC runs' AED / VAED at 2e5 steps (the Table 1
# presets), each method's two seeds trained together as one ensemble (tirl.seeds), under the protocol of
# grids/results-ip-paper-budget.yaml (the rows pool with seeds 1-3).
# `tirl grid run grids/results-ip-paper-budget-official-stats-s45.yaml --workers 2 --db results/tirl.db --root runs/grid`
name: results-ip
envs: [InvertedPendulum-v5]
defenses:
  none: {}
  bdr: {}
seeds: [4, 5]
train: {norm_freeze: never}
denoisers: [aed, vaed]
evaluate:
  attacks: [random, action-diff, min-q, robust-sarsa, pa-ad]
  threats: [gray, white]
  episodes: 50
  budget: 0.25
threads: 1
ensemble: true
