# The paper's BDR ablation figure: Hopper-v5, bin width bW swept, return vs eps under Random, Action Diff
# and Min Q (gray-box). bW = 0.15 is the preset, so those runs are the main grid's (same config hash).
name: ablation-bw-hopper
envs: [Hopper-v5]
defenses:
  none: {}
  bdr: {bin_width: [0.05, 0.1, 0.15, 0.2, 0.3]}
seeds: [1, 2, 3]
train: {}
evaluate:
  attacks: [random, action-diff, min-q]
  eps: [0.025, 0.05, 0.075, 0.1, 0.15]
  threats: [gray]
  episodes: 50
