# The paper's VQ ablation figure: Reacher-v5, codebook size K swept, return vs eps under Random,
# Action Diff and Min Q (gray-box). K = 2e5 is the preset, shared with the main grid.
name: ablation-k-reacher
envs: [Reacher-v5]
defenses:
  none: {}
  vq: {codebook_size: [1000, 10000, 50000, 100000, 200000]}
seeds: [1, 2, 3]
train: {}
evaluate:
  attacks: [random, action-diff, min-q]
  eps: [0.25, 0.5, 1.0, 1.5, 2.0]
  threats: [gray]
  episodes: 50
