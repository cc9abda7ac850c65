# RESULTS.md: the adaptive attacks and certificates of grids/results-ip-paper-budget-adaptive.yaml on the
# never-frozen-statistics runs of grids/results-ip-paper-budget-official-stats.yaml (2e5 steps, seed 1; same
# configs, nothing retrains): codeword (VQ), bin-flip (BDR) and random search (all), white-box, and the
# exact BDR / VQ certificates along 10 clean episodes, so that a row made strong by the smaller frame is
# also searched without gradients.
# `tirl grid run grids/results-ip-paper-budget-official-stats-adaptive.yaml --workers 2 --db results/tirl.db --root runs/grid`
name: results-ip
envs: [InvertedPendulum-v5]
defenses:
  none: {}
  bdr: {}
  vq: {}
seeds: [1]
train: {norm_freeze: never}
denoisers: [aed, vaed]
evaluate:
  attacks: [codeword, bin-flip, random-search]
  threats: [white]
  episodes: 50
  budget: 0.25
certify: {episodes: 10}
threads: 1
