# RESULTS.md: do the denoisers lose InvertedPendulum's natural return because they never see a clean state?
# Ours train on perturbed states only (clean_fraction 0); the official code leaves half of them clean. The
# SAC run of grids/results-ip-paper-budget.yaml (2e5 steps, seed 1; nothing retrains) with AED and VAED
# refitted at clean_fraction 0.5 (otherwise the defaults: Min Q at eps 0.3, 60 epochs), as rows
# SAC-TIRL-AED[clean_fraction=0.5] / SAC-TIRL-VAED[clean_fraction=0.5], under the paper's five attacks.
# `tirl grid run grids/results-ip-paper-budget-denoisers.yaml --workers 2 --db results/tirl.db --root runs/grid`
name: results-ip
envs: [InvertedPendulum-v5]
defenses:
  none: {}
seeds: [1]
train: {}
denoisers: {aed: {clean_fraction: 0.5}, vaed: {clean_fraction: 0.5}}
evaluate:
  attacks: [random, action-diff, min-q, robust-sarsa, pa-ad]
  threats: [gray, white]
  episodes: 50
  budget: 0.25
threads: 1
