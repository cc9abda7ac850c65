# RESULTS.md, beyond the paper: SAC-PA-ATLA and SAC-TIRL-VQ+SA on InvertedPendulum-v5, the five seeds of
# grids/results-ip.yaml with its settings, into the same database:
# `tirl grid run grids/results-ip-robust.yaml --workers 2 --db results/tirl.db --root runs/grid`.
name: results-ip-robust
envs: [InvertedPendulum-v5]
defenses:
  none: {atla_steps: 5000}                       # SAC-PA-ATLA: 5 director trainings of 5k PPO steps
  vq: {codebook_size: 5000, sa_reg: 0.5}         # SAC-TIRL-VQ+SA
seeds: [1, 2, 3, 4, 5]
train: {steps: 10000}
evaluate:
  attacks: [random, action-diff, min-q, robust-sarsa, pa-ad]
  threats: [gray, white]
  episodes: 50
  budget: 0.25
threads: 1
