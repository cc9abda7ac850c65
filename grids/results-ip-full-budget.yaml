# RESULTS.md: is PA-AD weakened by the quarter training budget the main grids give it (on Reacher and Hopper
# it was, against SAC)? PA-AD at its full default budget (budget 1.0: 4x the director training) on the SAC,
# BDR and VQ runs of grids/results-ip.yaml (gray-box, eps 0.3; same configs, nothing retrains).
# `tirl grid run grids/results-ip-full-budget.yaml --workers 2 --db results/tirl.db --root runs/grid`
name: results-ip
envs: [InvertedPendulum-v5]
defenses:
  none: {}
  bdr: {}
  vq: {codebook_size: 5000}
seeds: [1, 2]                                    # of the main grid's 5
train: {steps: 10000}
evaluate:
  attacks: [pa-ad]
  threats: [gray]
  episodes: 50
  budget: 1.0
threads: 1
ensemble: true
