# RESULTS.md, Hopper-v5 at a reduced budget (the paper: 1e6 steps, K = 5e5, 5 seeds): 6 methods x 2 seeds at
# 5e4 steps (what this 2-core machine allowed), the paper's five attacks at its eps 0.075, gray- and white-box,
# 50 paired episodes, RS/PA-AD at a quarter of their default training budget. SAC-TIRL-AED/VAED are the SAC
# runs with a denoiser (preset eps 0.1).
# `tirl grid run grids/results-hopper.yaml --workers 2 --db results/tirl.db --root runs/grid`, then
# `tirl report --db results/tirl.db --env Hopper-v5 --paper`.
name: results-hopper
envs: [Hopper-v5]
defenses:
  none: [{}, {sa_reg: 0.5}]                      # SAC and SAC-SA
  bdr: {}                                        # preset bW = 0.15
  vq: {codebook_size: 25000}                     # K <= the states a 5e4-step run sees
seeds: [1, 2]
train: {steps: 50000}
denoisers: [aed, vaed]
evaluate:
  attacks: [random, action-diff, min-q, robust-sarsa, pa-ad]
  threats: [gray, white]
  episodes: 50
  budget: 0.25
threads: 1
ensemble: true
