# RESULTS.md, InvertedPendulum-v5 at a reduced budget (the paper: 2e5 steps, K = 3e5, 5 seeds): 6 methods x 5 seeds,
# the paper's five attacks at eps 0.3, gray- and white-box, 50 paired episodes, RS/PA-AD at a quarter of
# their default training budget. SAC-TIRL-AED/VAED are the SAC runs with a denoiser (`denoisers:`).
# grids/results-ip-robust.yaml adds SAC-PA-ATLA and SAC-TIRL-VQ+SA (one seed) to the same database.
# `tirl grid run grids/results-ip.yaml --workers 2 --db results/tirl.db --root runs/grid`, then
# `tirl report --db results/tirl.db --env InvertedPendulum-v5`.
name: results-ip
envs: [InvertedPendulum-v5]
defenses:
  none: [{}, {sa_reg: 0.5}]                      # SAC and SAC-SA
  bdr: {}                                        # preset bW = 0.05
  vq: {codebook_size: 5000}                      # K <= the states a 1e4-step run sees
seeds: [1, 2, 3, 4, 5]
train: {steps: 10000}
denoisers: [aed, vaed]                           # SAC-TIRL-AED, SAC-TIRL-VAED: fitted to each SAC run
evaluate:
  attacks: [random, action-diff, min-q, robust-sarsa, pa-ad]
  threats: [gray, white]
  episodes: 50
  budget: 0.25
threads: 1
ensemble: true                                   # SAC, SAC-SA, BDR: a cell's seeds as one batched ensemble
