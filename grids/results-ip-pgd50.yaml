# RESULTS.md: does a stronger gradient attack close the gap to the adaptive searches? Min Q
# with 50 PGD steps of 2.5 eps / 50, 2 random restarts, each state keeping its most harmful iterate, on the
# SAC, BDR and VQ runs of grids/results-ip.yaml (white-box; same configs, nothing retrains). A table of its
# own in the report (its options differ from the paper protocol's 10 steps of eps / 10).
# `tirl grid run grids/results-ip-pgd50.yaml --workers 2 --db results/tirl.db --root runs/grid`
name: results-ip
envs: [InvertedPendulum-v5]
defenses:
  none: {}
  bdr: {}
  vq: {codebook_size: 5000}
seeds: [1, 2, 3, 4, 5]
train: {steps: 10000}
evaluate:
  attacks: [min-q]
  threats: [white]
  episodes: 50
  budget: 0.25
  options: {steps: 50, step_size: 0.015, restarts: 2, keep_best: true}
threads: 1
