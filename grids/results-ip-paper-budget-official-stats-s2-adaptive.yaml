# RESULTS.md: the adaptive attacks and certificates of grids/results-ip-paper-budget-official-stats-adaptive.yaml
# on the seed-2 runs of grids/results-ip-paper-budget-official-stats-s2.yaml (never-frozen statistics, 2e5 steps;
# same configs, nothing retrains): codeword (VQ), bin-flip (BDR) and random search (all), white-box, and the
# exact BDR / VQ certificates along 10 clean episodes.
# `tirl grid run grids/results-ip-paper-budget-official-stats-s2-adaptive.yaml --workers 2 --db results/tirl.db --root runs/grid`
name: results-ip
envs: [InvertedPendulum-v5]
defenses:
  none: {}
  bdr: {}
  vq: {}
seeds: [2]
train: {norm_freeze: never}
denoisers: [aed, vaed]
evaluate:
  attacks: [codeword, bin-flip, random-search]
  threats: [white]
  episodes: 50
  budget: 0.25
certify: {episodes: 10}
threads: 1
