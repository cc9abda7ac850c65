# RESULTS.md, Reacher-v5: every row of its tables and its ablation plots, one block per experiment.
#   tirl grid run grids/results/reacher.yaml --workers 2 --db results/tirl.db --root runs/grid
# runs them all (each resumes where it stopped; blocks share runs by config hash, so nothing trains twice);
# `--block NAME` runs one, `tirl report --db results/tirl.db --env Reacher-v5 --out results/` reads them.
# Protocol (file keys, every block's defaults): the paper's five attacks at its eps 1.0, gray- and white-box,
# 50 paired episodes, RS / PA-AD at a quarter of their default training budget.
#
# The grid files this one replaced (git history before this file), each reproduced by (with the options above):
#   results-reacher.yaml                              tirl grid run grids/results/reacher.yaml --block main
#   results-reacher-adaptive.yaml                     tirl grid run grids/results/reacher.yaml --block adaptive
#   results-reacher-pgd50.yaml                        tirl grid run grids/results/reacher.yaml --block pgd50
#   results-reacher-full-budget.yaml                  tirl grid run grids/results/reacher.yaml --block full-budget
#   results-reacher-full-budget-s45.yaml              tirl grid run grids/results/reacher.yaml --block full-budget-all
#   results-reacher-paper-budget.yaml                 tirl grid run grids/results/reacher.yaml --block paper-budget
#   results-reacher-paper-budget-adaptive.yaml        tirl grid run grids/results/reacher.yaml --block paper-budget-adaptive
#   results-reacher-paper-budget-pgd50.yaml           tirl grid run grids/results/reacher.yaml --block paper-budget-pgd50
#   results-reacher-official-stats.yaml               tirl grid run grids/results/reacher.yaml --block main --set train.norm_freeze=never
#   results-reacher-official-stats-adaptive.yaml      tirl grid run grids/results/reacher.yaml --block adaptive --set train.norm_freeze=never
#   results-reacher-ablation.yaml                     tirl grid run grids/results/reacher.yaml --block ablation
name: results-reacher
envs: [Reacher-v5]
evaluate:
  attacks: [random, action-diff, min-q, robust-sarsa, pa-ad]
  threats: [gray, white]
  episodes: 50
  budget: 0.25
threads: 1
blocks:
  # At a reduced budget (the paper: 2e5 steps, K = 2e5): 2e4 steps, 5 seeds, SAC, SAC-SA (kappa 0.5),
  # SAC-TIRL-BDR (preset bW 0.4), SAC-TIRL-VQ (K <= the states a 2e4-step run sees) and the SAC runs'
  # denoisers (SAC-TIRL-AED / VAED, preset eps 0.25); a cell's seeds train as one batched ensemble.
  main:
    defenses: {none: [{}, {sa_reg: 0.5}], bdr: {}, vq: {codebook_size: 10000}}
    seeds: [1, 2, 3, 4, 5]
    train: {steps: 20000}
    denoisers: [aed, vaed]
    ensemble: true
  # Gradient-free searches through each agent's own T (codeword: VQ, bin-flip: BDR, random search: all),
  # white-box by nature, and the exact BDR / VQ certificates at the same eps along 10 clean episodes.
  adaptive:
    defenses: {none: [{}, {sa_reg: 0.5}], bdr: {}, vq: {codebook_size: 10000}}
    seeds: [1, 2, 3, 4, 5]
    train: {steps: 20000}
    denoisers: [aed, vaed]
    evaluate: {attacks: [codeword, bin-flip, random-search], threats: [white]}
    certify: {episodes: 10}
  # White-box Min Q with 50 PGD steps of 2.5 eps / 50, 2 random restarts, each state keeping its most harmful
  # iterate, on SAC (with and without its denoisers), BDR and VQ.
  pgd50:
    defenses: {none: {}, bdr: {}, vq: {codebook_size: 10000}}
    seeds: [1, 2, 3, 4, 5]
    train: {steps: 20000}
    denoisers: [aed, vaed]
    evaluate: {attacks: [min-q], threats: [white], options: {steps: 50, step_size: 0.05, restarts: 2, keep_best: true}}
    ensemble: true
  # RS and PA-AD at their full default budget (4x the critic / director training): SAC, BDR and VQ gray-box
  # (seed 3's checkpoint was not kept), and every method, gray- and white-box, at seeds 4-5.
  full-budget:
    defenses: {none: {}, bdr: {}, vq: {codebook_size: 10000}}
    seeds: [1, 2, 4, 5]
    train: {steps: 20000}
    evaluate: {attacks: [robust-sarsa, pa-ad], threats: [gray], budget: 1.0}
    ensemble: true
  full-budget-all:
    defenses: {none: [{}, {sa_reg: 0.5}], bdr: {}, vq: {codebook_size: 10000}}
    seeds: [4, 5]
    train: {steps: 20000}
    denoisers: [aed, vaed]
    evaluate: {attacks: [robust-sarsa, pa-ad], budget: 1.0}
    ensemble: true
  # At the paper's budget (2e5 steps, K = 2e5, bW = 0.4: the Table 1 presets), seed 1: SAC, SAC-TIRL-BDR,
  # SAC-TIRL-VQ and the SAC run's denoisers, beside the 2e4-step rows; their adaptive attacks and certificates
  # and their 50-step PGD Min Q.
  paper-budget:
    defenses: {none: {}, bdr: {}, vq: {}}
    seeds: [1]
    denoisers: [aed, vaed]
  paper-budget-adaptive:
    defenses: {none: {}, bdr: {}, vq: {}}
    seeds: [1]
    denoisers: [aed, vaed]
    evaluate: {attacks: [codeword, bin-flip, random-search], threats: [white]}
    certify: {episodes: 10}
  paper-budget-pgd50:
    defenses: {none: {}, bdr: {}, vq: {}}
    seeds: [1]
    denoisers: [aed, vaed]
    evaluate: {attacks: [min-q], threats: [white], options: {steps: 50, step_size: 0.05, restarts: 2, keep_best: true}}
  # Is the normalizer's frame on Reacher what it is on InvertedPendulum? main's six methods trained with the
  # official code's never-frozen statistics (rows "(norm_freeze=never, ...)"), evaluated in their own final
  # statistics, and their adaptive attacks and certificates (the same as main and adaptive with
  # --set train.norm_freeze=never).
  official-stats:
    defenses: {none: [{}, {sa_reg: 0.5}], bdr: {}, vq: {codebook_size: 10000}}
    seeds: [1, 2, 3, 4, 5]
    train: {steps: 20000, norm_freeze: never}
    denoisers: [aed, vaed]
    ensemble: true
  official-stats-adaptive:
    defenses: {none: [{}, {sa_reg: 0.5}], bdr: {}, vq: {codebook_size: 10000}}
    seeds: [1, 2, 3, 4, 5]
    train: {steps: 20000, norm_freeze: never}
    denoisers: [aed, vaed]
    evaluate: {attacks: [codeword, bin-flip, random-search], threats: [white]}
    certify: {episodes: 10}
  # Ablations at the 2e4-step budget, seed 1: BDR bin width bW over the paper's Reacher search set and VQ
  # codebook size K up to the 2e4 states a run sees (the paper: K up to 2e5; its bW figure is on Hopper),
  # return vs eps under Random, Action Diff and Min Q, gray-box. SAC, bW 0.4 and K 1e4 are main's runs.
  ablation:
    name: results-reacher-ablation
    defenses: {none: {}, bdr: {bin_width: [0.1, 0.25, 0.4, 0.5]}, vq: {codebook_size: [1000, 3000, 10000]}}
    seeds: [1]
    train: {steps: 20000}
    evaluate: {attacks: [random, action-diff, min-q], eps: [0.25, 0.5, 1.0, 1.5, 2.0], threats: [gray]}
