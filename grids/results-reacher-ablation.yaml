# RESULTS.md's ablations at the reduced Reacher-v5 budget of grids/results-reacher.yaml (2e4 steps, seed 1):
# BDR bin width bW over the paper's Reacher search set {0.1, 0.25, 0.4, 0.5} (the paper's bW figure is on
# Hopper at 1e6 steps) and VQ codebook size K up to the 2e4 states a run sees (the paper: K up to 2e5).
# Return vs eps under Random, Action Diff and Min Q, gray-box. SAC, bW = 0.4 and K = 1e4 seed 1 are the
# main grid's runs (same config, same hash), trained once.
# `tirl grid run grids/results-reacher-ablation.yaml --workers 2 --db results/tirl.db --root runs/grid`, then
# `tirl report --db results/tirl.db --env Reacher-v5 --out results/` (writes the return-vs-eps plots).
name: results-reacher-ablation
envs: [Reacher-v5]
defenses:
  none: {}
  bdr: {bin_width: [0.1, 0.25, 0.4, 0.5]}
  vq: {codebook_size: [1000, 3000, 10000]}
seeds: [1]
train: {steps: 20000}
evaluate:
  attacks: [random, action-diff, min-q]
  eps: [0.25, 0.5, 1.0, 1.5, 2.0]
  threats: [gray]
  episodes: 50
  budget: 0.25
threads: 1
