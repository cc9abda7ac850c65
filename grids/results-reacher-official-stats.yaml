# RESULTS.md: is the normalizer's frame on Reacher what it is on InvertedPendulum? SAC and SAC-TIRL-BDR of
# grids/results-reacher.yaml (2e4 steps, 5 seeds, the Table 1 presets) trained with the official code's
# never-frozen statistics (`norm_freeze: never`, rows "(norm_freeze=never, ...)") and evaluated under that
# grid's protocol (eps 1.0 in their own final statistics), beside its frozen-at-warm-up rows.
# `tirl grid run grids/results-reacher-official-stats.yaml --workers 2 --db results/tirl.db --root runs/grid`
name: results-reacher
envs: [Reacher-v5]
defenses:
  none: {}
  bdr: {}
seeds: [1, 2, 3, 4, 5]
train: {steps: 20000, norm_freeze: never}
evaluate:
  attacks: [random, action-diff, min-q, robust-sarsa, pa-ad]
  threats: [gray, white]
  episodes: 50
  budget: 0.25
threads: 1
ensemble: true
