# RESULTS.md: the 50-step PGD Min Q of grids/results-ip-pgd50.yaml (50 steps of 2.5 eps / 50, 2 random
# restarts, each state keeping its most harmful iterate) on the paper-budget runs of
# grids/results-ip-paper-budget.yaml (2e5 steps, seed 1; SAC with and without its AED / VAED, BDR, VQ).
# `tirl grid run grids/results-ip-paper-budget-pgd50.yaml --workers 2 --db results/tirl.db --root runs/grid`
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
  attacks: [min-q]
  threats: [white]
  episodes: 50
  budget: 0.25
  options: {steps: 50, step_size: 0.015, restarts: 2, keep_best: true}
threads: 1
