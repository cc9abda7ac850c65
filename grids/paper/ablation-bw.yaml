# The paper's BDR ablation figure: Hopper-v5 at its budget, bin width bW swept, return vs eps under Random,
# Action Diff and Min Q (gray-box). bW = 0.15 is the preset, so those runs are grids/paper/tables-2-3.yaml's.
#   tirl grid run grids/paper/ablation-bw.yaml --workers N, then `tirl report --out DIR` (the return-vs-eps plot).
#
# The grid file this one replaced (git history before this file), reproduced by (with the options above):
#   ablation-bw-hopper.yaml             tirl grid run grids/paper/ablation-bw.yaml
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
