# RESULTS.md: the adaptive attacks and certificates of grids/results-reacher-adaptive.yaml on the runs of
# grids/results-reacher-official-stats.yaml (never-frozen statistics, 2e4 steps, 5 seeds; same configs, nothing
# retrains): codeword (VQ), bin-flip (BDR) and random search (all), white-box, and the exact BDR and VQ
# certificates along 10 clean episodes.
# `tirl grid run grids/results-reacher-official-stats-adaptive.yaml --workers 2 --db results/tirl.db --root runs/grid`
name: results-reacher
envs: [Reacher-v5]
defenses:
  none: [{}, {sa_reg: 0.5}]
  bdr: {}
  vq: {codebook_size: 10000}
seeds: [1, 2, 3, 4, 5]
train: {steps: 20000, norm_freeze: never}
denoisers: [aed, vaed]
evaluate:
  attacks: [codeword, bin-flip, random-search]
  threats: [white]
  episodes: 50
  budget: 0.25
certify: {episodes: 10}
threads: 1
