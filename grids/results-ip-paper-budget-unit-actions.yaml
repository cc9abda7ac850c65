# RESULTS.md: is InvertedPendulum easier to defend with the official code's action range? Its policy's [-1, 1]
# went to the environment unscaled, so its pendulum used a third of the [-3, 3] force range
# (../shared/research/official-code-facts.md, section 1); ours rescales to the bounds. SAC and SAC-TIRL-BDR
# at the paper's budget (2e5 steps, bW = 0.05), seed 1, trained and evaluated with `action_range: unit`
# (rows "(action_range=unit, ...)"), under the protocol of grids/results-ip-paper-budget.yaml.
# `tirl grid run grids/results-ip-paper-budget-unit-actions.yaml --workers 2 --db results/tirl.db --root runs/grid`
name: results-ip
envs: [InvertedPendulum-v5]
defenses:
  none: {}
  bdr: {}
seeds: [1]
train: {action_range: unit}
evaluate:
  attacks: [random, action-diff, min-q, robust-sarsa, pa-ad]
  threats: [gray, white]
  episodes: 50
  budget: 0.25
threads: 1
