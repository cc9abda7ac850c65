# RESULTS.md: is the normalizer's frame on Reacher what it is on InvertedPendulum? The six methods of
# grids/results-reacher.yaml (2e4 steps, 5 seeds, the Table 1 presets) trained with the official code's
# never-frozen statistics (`norm_freeze: never`, rows "(norm_freeze=never, ...)") and evaluated under that
# grid's protocol (eps 1.0 in their own final statistics), beside its frozen-at-warm-up rows.
# `tirl grid run grids/results-reacher-official-stats.yaml --workers 2 --db results/tirl.db --root runs/grid`
name: results-reacher
envs: [Reacher-v5]
defenses:
  none: [{}, {sa_reg: 0.5}]                      # SAC and SAC-SA
  bdr: {}                                        # preset bW = 0.4
  vq: {codebook_size: 10000}                     # K <= the states a 2e4-step run sees
seeds: [1, 2, 3, 4, 5]
train: {steps: 20000, norm_freeze: never}
denoisers: [aed, vaed]
evaluate:
  attacks: [random, action-diff, min-q, robust-sarsa, pa-ad]
  threats: [gray, white]
  episodes: 50
  budget: 0.25
threads: 1
ensemble: true
