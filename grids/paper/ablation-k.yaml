# The paper's VQ ablation figure: Reacher-v5 at its budget, codebook size K swept, return vs eps under Random,
# Action Diff and Min Q (gray-box). K = 2e5 is the preset, so those runs are grids/paper/tables-2-3.yaml's.
#   tirl grid run grids/paper/ablation-k.yaml --workers N, then `tirl report --out DIR` (the return-vs-eps plot).
#
# The grid file this one replaced (git history before this file), reproduced by (with the options above):
#   ablation-k-reacher.yaml             tirl grid run grids/paper/ablation-k.yaml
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
