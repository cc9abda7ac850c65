# RESULTS.md: the 50-step PGD Min Q of grids/results-ip-pgd50.yaml on Reacher: 50 PGD steps of 2.5 eps / 50,
# 2 random restarts, each state keeping its most harmful iterate, on the SAC (with and without its AED and VAED
# denoisers), BDR and VQ runs
# of grids/results-reacher.yaml (white-box, eps 1.0; same configs, nothing retrains).
# `tirl grid run grids/results-reacher-pgd50.yaml --workers 2 --db results/tirl.db --root runs/grid`
name: results-reacher
envs: [Reacher-v5]
defenses:
  none: {}
  bdr: {}
  vq: {codebook_size: 10000}
seeds: [1, 2, 3, 4, 5]
denoisers: [aed, vaed]
train: {steps: 20000}
evaluate:
  attacks: [min-q]
  threats: [white]
  episodes: 50
  budget: 0.25
  options: {steps: 50, step_size: 0.05, restarts: 2, keep_best: true}
threads: 1
ensemble: true
