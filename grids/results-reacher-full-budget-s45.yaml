# RESULTS.md: RS and PA-AD at their full default budget (budget 1.0: 4x the critic / director training) on
# every Reacher-v5 method of grids/results-reacher.yaml, gray- and white-box, seeds 4 and 5 (the runs whose
# checkpoints were at hand; grids/results-reacher-full-budget.yaml has SAC, BDR, VQ gray-box on more seeds).
# `tirl grid run grids/results-reacher-full-budget-s45.yaml --workers 2 --db results/tirl.db --root runs/grid`
name: results-reacher
envs: [Reacher-v5]
defenses:
  none: [{}, {sa_reg: 0.5}]                      # SAC and SAC-SA
  bdr: {}
  vq: {codebook_size: 10000}
seeds: [4, 5]
train: {steps: 20000}
denoisers: [aed, vaed]                           # SAC-TIRL-AED, SAC-TIRL-VAED
evaluate:
  attacks: [robust-sarsa, pa-ad]
  threats: [gray, white]
  episodes: 50
  budget: 1.0
threads: 1
ensemble: true
