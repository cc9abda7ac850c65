# RESULTS.md: the official evaluation scripts never pass --bdr_step, so they attack every BDR agent through
# BDR(bW = 0.1, floor), whatever bW it trained with (../shared/research/official-code-facts.md, item 7). This
# grid evaluates the paper-budget SAC and SAC-TIRL-BDR runs of grids/results-ip-paper-budget.yaml (seed 1,
# nothing retrains) with that T in place of their own, under the paper's five attacks, gray- and white-box.
# `tirl grid run grids/results-ip-paper-budget-official-eval.yaml --workers 2 --db results/tirl.db --root runs/grid`
name: results-ip
envs: [InvertedPendulum-v5]
defenses:
  none: {}
  bdr: {}
seeds: [1]
train: {}
test_transforms: [bdr:0.1:floor]
evaluate:
  attacks: [random, action-diff, min-q, robust-sarsa, pa-ad]
  threats: [gray, white]
  episodes: 50
  budget: 0.25
threads: 1
