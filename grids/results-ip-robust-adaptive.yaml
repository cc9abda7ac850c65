# RESULTS.md's adaptive attacks and certificates on the runs of grids/results-ip-robust.yaml (SAC-PA-ATLA and
# SAC-TIRL-VQ+SA, 5 seeds; same configs, so nothing retrains): codeword for the VQ+SA runs, random search for
# both, white-box, and the exact VQ certificates along 10 clean episodes, as grids/results-ip-adaptive.yaml
# does for the main grid.
# `tirl grid run grids/results-ip-robust-adaptive.yaml --workers 2 --db results/tirl.db --root runs/grid`
name: results-ip-robust
envs: [InvertedPendulum-v5]
defenses:
  none: {atla_steps: 5000}
  vq: {codebook_size: 5000, sa_reg: 0.5}
seeds: [1, 2, 3, 4, 5]
train: {steps: 10000}
evaluate:
  attacks: [codeword, bin-flip, random-search]
  threats: [white]
  episodes: 50
  budget: 0.25
certify: {episodes: 10}
threads: 1
