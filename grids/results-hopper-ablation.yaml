# RESULTS.md's bW ablation at the reduced Hopper-v5 budget of grids/results-hopper.yaml (5e4 steps, seed 1):
# BDR bin width bW in {0.05, 0.15, 0.3} around the preset 0.15 (the paper's figure: Hopper at 1e6 steps), return
# vs eps under Random, Action Diff and Min Q, gray-box. SAC and bW = 0.15 seed 1 are the main grid's runs
# (same config, same hash), trained once.
# `tirl grid run grids/results-hopper-ablation.yaml --workers 2 --db results/tirl.db --root runs/grid`, then
# `tirl report --db results/tirl.db --env Hopper-v5 --out results/` (writes the return-vs-eps plot).
name: results-hopper-ablation
envs: [Hopper-v5]
defenses:
  none: {}
  bdr: {bin_width: [0.05, 0.15, 0.3]}
seeds: [1]
train: {steps: 50000}
evaluate:
  attacks: [random, action-diff, min-q]
  eps: [0.025, 0.05, 0.075, 0.1, 0.15]
  threats: [gray]
  episodes: 50
  budget: 0.25
threads: 1
