# RESULTS.md, Hopper-v5 at a reduced budget (the paper: 1e6 steps, K = 5e5, 5 seeds): every row of its
# tables and its bW ablation plot, one block per experiment.
#   tirl grid run grids/results/hopper.yaml --workers 2 --db results/tirl.db --root runs/grid
# runs them all (each resumes where it stopped; blocks share runs by config hash, so nothing trains twice);
# `--block NAME` runs one, `tirl report --db results/tirl.db --env Hopper-v5 --out results/` reads them.
# Protocol (file keys, every block's defaults): 5e4 steps (what this 2-core machine allowed), the paper's five
# attacks at its eps 0.075, gray- and white-box, 50 paired episodes, RS / PA-AD at a quarter of their
# default training budget.
#
# The grid files this one replaced (git history before this file), each reproduced by (with the options above):
#   results-hopper.yaml                 tirl grid run grids/results/hopper.yaml --block main
#   results-hopper-adaptive.yaml        tirl grid run grids/results/hopper.yaml --block adaptive
#   results-hopper-pgd50.yaml           tirl grid run grids/results/hopper.yaml --block pgd50
#   results-hopper-full-budget.yaml     tirl grid run grids/results/hopper.yaml --block full-budget
#   results-hopper-ablation.yaml        tirl grid run grids/results/hopper.yaml --block ablation
name: results-hopper
envs: [Hopper-v5]
train: {steps: 50000}
evaluate:
  attacks: [random, action-diff, min-q, robust-sarsa, pa-ad]
  threats: [gray, white]
  episodes: 50
  budget: 0.25
threads: 1
blocks:
  # SAC, SAC-SA (kappa 0.5), SAC-TIRL-BDR (preset bW 0.15), SAC-TIRL-VQ (K <= the states a 5e4-step run
  # sees) and the SAC runs' denoisers (preset eps 0.1), 2 seeds; a cell's seeds train as one batched ensemble.
  main:
    defenses: {none: [{}, {sa_reg: 0.5}], bdr: {}, vq: {codebook_size: 25000}}
    seeds: [1, 2]
    denoisers: [aed, vaed]
    ensemble: true
  # Gradient-free searches through each agent's own T (codeword: VQ, bin-flip: BDR, random search: all),
  # white-box by nature, and the exact BDR / VQ certificates at the same eps along 10 clean episodes.
  adaptive:
    defenses: {none: [{}, {sa_reg: 0.5}], bdr: {}, vq: {codebook_size: 25000}}
    seeds: [1, 2]
    denoisers: [aed, vaed]
    evaluate: {attacks: [codeword, bin-flip, random-search], threats: [white]}
    certify: {episodes: 10}
  # White-box Min Q with 50 PGD steps of 2.5 eps / 50, 2 random restarts, each state keeping its most harmful
  # iterate, on SAC (with and without its denoisers), BDR and VQ.
  pgd50:
    defenses: {none: {}, bdr: {}, vq: {codebook_size: 25000}}
    seeds: [1, 2]
    denoisers: [aed, vaed]
    evaluate: {attacks: [min-q], threats: [white], options: {steps: 50, step_size: 0.00375, restarts: 2, keep_best: true}}
    ensemble: true
  # RS and PA-AD at their full default budget (4x the critic / director training), gray-box.
  full-budget:
    defenses: {none: {}, bdr: {}, vq: {codebook_size: 25000}}
    seeds: [1, 2]
    evaluate: {attacks: [robust-sarsa, pa-ad], threats: [gray], budget: 1.0}
    ensemble: true
  # The bW ablation (the paper's figure: Hopper at 1e6 steps), seed 1: bW in {0.05, 0.15, 0.3} around the
  # preset, return vs eps under Random, Action Diff and Min Q, gray-box. SAC and bW 0.15 are main's runs.
  ablation:
    name: results-hopper-ablation
    defenses: {none: {}, bdr: {bin_width: [0.05, 0.15, 0.3]}}
    seeds: [1]
    evaluate: {attacks: [random, action-diff, min-q], eps: [0.025, 0.05, 0.075, 0.1, 0.15], threats: [gray]}
