# RESULTS.md's adaptive attacks on the runs of grids/results-reacher.yaml (same configs, so nothing retrains):
# gradient-free searches through each agent's own T, white-box by nature, that rule out gradient masking.
# The grid plans codeword for the VQ runs only and bin-flip for the BDR runs only; random-search for all;
# and the exact certificates of the BDR and VQ runs at the same eps along 10 clean episodes (`certify:`).
# `tirl grid run grids/results-reacher-adaptive.yaml --workers 2 --db results/tirl.db --root runs/grid`; the report
# puts them in a table of their own under the white-box table, beside the paper attacks' Worst.
name: results-reacher
envs: [Reacher-v5]
defenses:
  none: [{}, {sa_reg: 0.5}]
  bdr: {}
  vq: {codebook_size: 10000}
seeds: [1, 2, 3, 4, 5]
train: {steps: 20000}
denoisers: [aed, vaed]
evaluate:
  attacks: [codeword, bin-flip, random-search]
  threats: [white]
  episodes: 50
  budget: 0.25
certify: {episodes: 10}
threads: 1
