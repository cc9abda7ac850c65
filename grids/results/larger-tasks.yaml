# RESULTS.md, Walker2d-v5, HalfCheetah-v5 and Ant-v5 at a heavily reduced budget (the paper: 3e6 steps, 5 seeds):
# SAC, SAC-TIRL-BDR (preset bW) and SAC-TIRL-VQ at 2e4 steps, one seed, the five attacks at each task's preset
# eps, gray- and white-box, 50 paired episodes, RS/PA-AD at a quarter of their default training budget. These
# agents are early in training: the rows show the pipeline on the larger tasks, not the paper's claims.
#   tirl grid run grids/results/larger-tasks.yaml --workers 2 --db results/tirl.db --root runs/grid
# then `tirl report --db results/tirl.db --paper --out results/`.
#
# The grid file this one replaced (git history before this file), reproduced by (with the options above):
#   results-reduced.yaml                tirl grid run grids/results/larger-tasks.yaml
name: results-reduced
envs: [Walker2d-v5, HalfCheetah-v5, Ant-v5]
defenses:
  none: {}                                       # SAC
  bdr: {}                                        # preset bW per task
  vq: {codebook_size: 10000}                     # K <= the states a 2e4-step run sees
seeds: [1]
train: {steps: 20000}
evaluate:
  attacks: [random, action-diff, min-q, robust-sarsa, pa-ad]
  threats: [gray, white]
  episodes: 50
  budget: 0.25
threads: 1
