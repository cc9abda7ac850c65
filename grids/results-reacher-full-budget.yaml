# RESULTS.md: are RS and PA-AD weakened by the quarter training budget the main grids give them? The same
# two attacks at their full default budget (budget 1.0: 4x the critic / director training) on the SAC, BDR
# and VQ runs of grids/results-reacher.yaml (gray-box, eps 1.0; same configs, nothing retrains).
# `tirl grid run grids/results-reacher-full-budget.yaml --workers 2 --db results/tirl.db --root runs/grid`
name: results-reacher
envs: [Reacher-v5]
defenses:
  none: {}
  bdr: {}
  vq: {codebook_size: 10000}
seeds: [1, 2, 4, 5]                              # of the main grid's 5: seed 3's checkpoint was not kept
train: {steps: 20000}
evaluate:
  attacks: [robust-sarsa, pa-ad]
  threats: [gray]
  episodes: 50
  budget: 1.0
threads: 1
ensemble: true
