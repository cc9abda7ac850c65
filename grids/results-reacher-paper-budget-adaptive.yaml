# RESULTS.md: the adaptive attacks and certificates of grids/results-reacher-adaptive.yaml on the paper-budget
# runs of grids/results-reacher-paper-budget.yaml (2e5 steps, seed 1; same configs, nothing retrains): codeword
# (VQ), bin-flip (BDR), random search (all), white-box, and the exact BDR / VQ certificates along 10 clean
# episodes (its 50-step PGD Min Q: grids/results-reacher-paper-budget-pgd50.yaml).
# `tirl grid run grids/results-reacher-paper-budget-adaptive.yaml --workers 2 --db results/tirl.db --root runs/grid`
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
  attacks: [codeword, bin-flip, random-search]
  threats: [white]
  episodes: 50
  budget: 0.25
certify: {episodes: 10}
threads: 1
