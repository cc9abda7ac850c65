# RESULTS.md, Reacher-v5 at a reduced budget (the paper: 2e5 steps, K = 2e5, 5 seeds): 6 methods x 5 seeds,
# the paper's five attacks at its eps 1.0, gray- and white-box, 50 paired episodes, RS/PA-AD at a quarter of
# their default training budget. SAC-TIRL-AED/VAED are the SAC runs with a denoiser (preset eps 0.25).
# `tirl grid run grids/results-reacher.yaml --workers 2 --db results/tirl.db --root runs/grid`, then
# `tirl report --db results/tirl.db --env Reacher-v5 --paper`.
name: results-reacher
envs: [Reacher-v5]
defenses:
  none: [{}, {sa_reg: 0.5}]                      # SAC and SAC-SA
  bdr: {}                                        # preset bW = 0.4
  vq: {codebook_size: 10000}                     # K <= the states a 2e4-step run sees
seeds: [1, 2, 3, 4, 5]
train: {steps: 20000}
denoisers: [aed, vaed]
evaluate:
  attacks: [random, action-diff, min-q, robust-sarsa, pa-ad]
  threats: [gray, white]
  episodes: 50
  budget: 0.25
threads: 1
ensemble: true
