# RESULTS.md, InvertedPendulum-v5 at the paper's budget (2e5 steps, K = 3e5, bW = 0.05: the Table 1 presets),
# seed 1: SAC, SAC-TIRL-BDR, SAC-TIRL-VQ and the SAC run's denoisers (SAC-TIRL-AED/VAED), the paper's five
# attacks at eps 0.3, gray- and white-box, 50 paired episodes, RS/PA-AD at a quarter of their default budget
# (as grids/results-ip.yaml, whose 1e4-step rows these sit beside in the same tables).
# `tirl grid run grids/results-ip-paper-budget.yaml --workers 2 --db results/tirl.db --root runs/grid`
name: results-ip
envs: [InvertedPendulum-v5]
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
