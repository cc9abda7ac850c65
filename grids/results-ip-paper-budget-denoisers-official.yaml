# RESULTS.md: AED on the SAC run of grids/results-ip-paper-budget.yaml (2e5 steps, seed 1; nothing retrains)
# fitted to the official code's perturbations, Action Diff PGD at eps 0.3 with half the states left clean
# (grids/results-ip-paper-budget-denoisers.yaml keeps the paper's Min Q), as the row
# SAC-TIRL-AED[attack=action-diff,clean_fraction=0.5], under the paper's five attacks.
# `tirl grid run grids/results-ip-paper-budget-denoisers-official.yaml --workers 2 --db results/tirl.db --root runs/grid`
name: results-ip
envs: [InvertedPendulum-v5]
defenses:
  none: {}
seeds: [1]
train: {}
denoisers: {aed: {attack: action-diff, clean_fraction: 0.5}}
evaluate:
  attacks: [random, action-diff, min-q, robust-sarsa, pa-ad]
  threats: [gray, white]
  episodes: 50
  budget: 0.25
threads: 1
