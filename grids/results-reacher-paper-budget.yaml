# RESULTS.md, Reacher-v5 at the paper's budget (2e5 steps, K = 2e5, bW = 0.4: the Table 1 presets), seed 1:
# SAC, SAC-TIRL-BDR, SAC-TIRL-VQ and the SAC run's denoisers (SAC-TIRL-AED/VAED), the paper's five attacks at
# eps 1.0, gray- and white-box, 50 paired episodes, RS/PA-AD at a quarter of their default budget (as
# grids/results-reacher.yaml, whose 2e4-step rows these sit beside in the same tables).
# `tirl grid run grids/results-reacher-paper-budget.yaml --workers 2 --db results/tirl.db --root runs/grid`
name: results-reacher
envs: [Reacher-v5]
defenses:
  none: {}
  bdr: {}
  vq: {}
seeds: [1]
train: {}
denoisers: [aed, vaed]
evaluate:
  attacks: [random, action-diff, min-q, robust-sarsa, pa-ad]
  threats: [gray, white]
  episodes: 50
  budget: 0.25
threads: 1
