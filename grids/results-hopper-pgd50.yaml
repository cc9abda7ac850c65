# RESULTS.md: the 50-step PGD Min Q of grids/results-ip-pgd50.yaml on Hopper: 50 PGD steps of 2.5 eps / 50,
# 2 random restarts, each state keeping its most harmful iterate, on the SAC (with and without its AED and VAED
# denoisers), BDR and VQ runs
# of grids/results-hopper.yaml (white-box, eps 0.075; same configs, nothing retrains).
# `tirl grid run grids/results-hopper-pgd50.yaml --workers 2 --db results/tirl.db --root runs/grid`
name: results-hopper
envs: [Hopper-v5]
defenses:
  none: {}
  bdr: {}
  vq: {codebook_size: 25000}
seeds: [1, 2]
denoisers: [aed, vaed]
train: {steps: 50000}
evaluate:
  attacks: [min-q]
  threats: [white]
  episodes: 50
  budget: 0.25
  options: {steps: 50, step_size: 0.00375, restarts: 2, keep_best: true}
threads: 1
ensemble: true
