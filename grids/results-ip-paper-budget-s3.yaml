# RESULTS.md, InvertedPendulum-v5 at the paper's budget, a third seed: SAC, SAC-TIRL-BDR and the SAC run's
# denoisers at 2e5 steps (bW = 0.05, the Table 1 presets), seed 3, with the protocol of
# grids/results-ip-paper-budget.yaml (seed 1 there; the rows pool into the same steps=200000 table rows).
# `tirl grid run grids/results-ip-paper-budget-s3.yaml --workers 2 --db results/tirl.db --root runs/grid`
name: results-ip
envs: [InvertedPendulum-v5]
defenses:
  none: {}
  bdr: {}
seeds: [3]
train: {}
denoisers: [aed, vaed]
evaluate:
  attacks: [random, action-diff, min-q, robust-sarsa, pa-ad]
  threats: [gray, white]
  episodes: 50
  budget: 0.25
threads: 1
