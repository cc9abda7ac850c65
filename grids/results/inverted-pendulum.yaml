# RESULTS.md, InvertedPendulum-v5: every row of its tables, one block per experiment.
#   tirl grid run grids/results/inverted-pendulum.yaml --workers 2 --db results/tirl.db --root runs/grid
# runs them all (each resumes where it stopped; blocks share runs by config hash, so nothing trains twice);
# `--block NAME` runs one, `tirl report --db results/tirl.db --env InvertedPendulum-v5` reads them.
# Protocol (file keys, every block's defaults): the paper's five attacks at the preset eps 0.3, gray- and
# white-box, 50 paired episodes, RS / PA-AD at a quarter of their default training budget.
#
# The grid files this one replaced (git history before this file), each reproduced by (with the options above):
#   results-ip.yaml                                      tirl grid run grids/results/inverted-pendulum.yaml --block main
#   results-ip-adaptive.yaml                             tirl grid run grids/results/inverted-pendulum.yaml --block adaptive
#   results-ip-pgd50.yaml                                tirl grid run grids/results/inverted-pendulum.yaml --block pgd50
#   results-ip-full-budget.yaml                          tirl grid run grids/results/inverted-pendulum.yaml --block full-budget
#   results-ip-robust.yaml                               tirl grid run grids/results/inverted-pendulum.yaml --block robust
#   results-ip-robust-adaptive.yaml                      tirl grid run grids/results/inverted-pendulum.yaml --block robust-adaptive
#   results-ip-paper-budget.yaml                         tirl grid run grids/results/inverted-pendulum.yaml --block paper-budget
#   results-ip-paper-budget-s2.yaml                      tirl grid run grids/results/inverted-pendulum.yaml --block paper-budget-seeds --seeds 2
#   results-ip-paper-budget-s3.yaml                      tirl grid run grids/results/inverted-pendulum.yaml --block paper-budget-seeds --seeds 3
#   results-ip-paper-budget-adaptive.yaml                tirl grid run grids/results/inverted-pendulum.yaml --block paper-budget-adaptive
#   results-ip-paper-budget-pgd50.yaml                   tirl grid run grids/results/inverted-pendulum.yaml --block paper-budget-pgd50
#   results-ip-paper-budget-denoisers.yaml               tirl grid run grids/results/inverted-pendulum.yaml --block denoisers-half-clean
#   results-ip-paper-budget-denoisers-official.yaml      tirl grid run grids/results/inverted-pendulum.yaml --block denoisers-official
#   results-ip-paper-budget-official-eval.yaml           tirl grid run grids/results/inverted-pendulum.yaml --block official-eval
#   results-ip-paper-budget-unit-actions.yaml            tirl grid run grids/results/inverted-pendulum.yaml --block unit-actions
#   results-ip-paper-budget-official-stats.yaml          tirl grid run grids/results/inverted-pendulum.yaml --block official-stats --seeds 1
#   results-ip-paper-budget-official-stats-s2.yaml       tirl grid run grids/results/inverted-pendulum.yaml --block official-stats --seeds 2
#   results-ip-paper-budget-official-stats-s3.yaml       tirl grid run grids/results/inverted-pendulum.yaml --block official-stats-seeds --seeds 3
#   results-ip-paper-budget-official-stats-s45.yaml      tirl grid run grids/results/inverted-pendulum.yaml --block official-stats-seeds --seeds 4-5
#   results-ip-paper-budget-official-stats-adaptive.yaml tirl grid run grids/results/inverted-pendulum.yaml --block official-stats-adaptive --seeds 1
#   results-ip-paper-budget-official-stats-s2-adaptive.yaml tirl grid run grids/results/inverted-pendulum.yaml --block official-stats-adaptive --seeds 2
#   results-ip-paper-budget-official-stats-s3-adaptive.yaml tirl grid run grids/results/inverted-pendulum.yaml --block official-stats-seeds-adaptive
name: results-ip
envs: [InvertedPendulum-v5]
evaluate:
  attacks: [random, action-diff, min-q, robust-sarsa, pa-ad]
  threats: [gray, white]
  episodes: 50
  budget: 0.25
threads: 1
blocks:
  # At a reduced budget (the paper: 2e5 steps, K = 3e5): 1e4 steps, 5 seeds, SAC, SAC-SA (kappa 0.5),
  # SAC-TIRL-BDR (preset bW 0.05), SAC-TIRL-VQ (K <= the states a 1e4-step run sees) and the SAC runs'
  # denoisers (SAC-TIRL-AED / VAED); a cell's seeds train as one batched ensemble.
  main:
    defenses: {none: [{}, {sa_reg: 0.5}], bdr: {}, vq: {codebook_size: 5000}}
    seeds: [1, 2, 3, 4, 5]
    train: {steps: 10000}
    denoisers: [aed, vaed]
    ensemble: true
  # Gradient-free searches through each agent's own T (codeword: VQ, bin-flip: BDR, random search: all),
  # white-box by nature, that rule out gradient masking; and the exact BDR / VQ certificates at the same eps
  # along 10 clean episodes. The report puts them in a table of their own.
  adaptive:
    defenses: {none: [{}, {sa_reg: 0.5}], bdr: {}, vq: {codebook_size: 5000}}
    seeds: [1, 2, 3, 4, 5]
    train: {steps: 10000}
    denoisers: [aed, vaed]
    evaluate: {attacks: [codeword, bin-flip, random-search], threats: [white]}
    certify: {episodes: 10}
  # Does a stronger gradient attack close the gap to the adaptive searches? White-box Min Q with 50 PGD steps
  # of 2.5 eps / 50, 2 random restarts, each state keeping its most harmful iterate (a table of its own).
  pgd50:
    defenses: {none: {}, bdr: {}, vq: {codebook_size: 5000}}
    seeds: [1, 2, 3, 4, 5]
    train: {steps: 10000}
    evaluate: {attacks: [min-q], threats: [white], options: {steps: 50, step_size: 0.015, restarts: 2, keep_best: true}}
    ensemble: true
  # Is PA-AD weakened by the quarter budget? PA-AD at its full default budget (4x the director training), gray-box.
  full-budget:
    defenses: {none: {}, bdr: {}, vq: {codebook_size: 5000}}
    seeds: [1, 2]
    train: {steps: 10000}
    evaluate: {attacks: [pa-ad], threats: [gray], budget: 1.0}
    ensemble: true
  # Beyond the paper: SAC-PA-ATLA (5 director trainings of 5k PPO steps) and SAC-TIRL-VQ+SA, main's settings,
  # then their adaptive attacks and VQ certificates.
  robust:
    name: results-ip-robust
    defenses: {none: {atla_steps: 5000}, vq: {codebook_size: 5000, sa_reg: 0.5}}
    seeds: [1, 2, 3, 4, 5]
    train: {steps: 10000}
  robust-adaptive:
    name: results-ip-robust
    defenses: {none: {atla_steps: 5000}, vq: {codebook_size: 5000, sa_reg: 0.5}}
    seeds: [1, 2, 3, 4, 5]
    train: {steps: 10000}
    evaluate: {attacks: [codeword, bin-flip, random-search], threats: [white]}
    certify: {episodes: 10}
  # At the paper's budget (2e5 steps, K = 3e5, bW = 0.05: the Table 1 presets): SAC, SAC-TIRL-BDR, SAC-TIRL-VQ
  # and the SAC run's denoisers at seed 1; SAC, BDR and denoisers at seeds 2-3 (their rows pool with seed 1's);
  # the adaptive attacks with certificates, and the 50-step PGD Min Q, on seed 1.
  paper-budget:
    defenses: {none: {}, bdr: {}, vq: {}}
    seeds: [1]
    denoisers: [aed, vaed]
  paper-budget-seeds:
    defenses: {none: {}, bdr: {}}
    seeds: [2, 3]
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
    evaluate: {attacks: [min-q], threats: [white], options: {steps: 50, step_size: 0.015, restarts: 2, keep_best: true}}
  # Do the denoisers lose natural return because they never see a clean state? The seed-1 SAC run's AED and
  # VAED refitted with half the states clean (the official code's), with Min Q perturbations (rows
  # SAC-TIRL-AED[clean_fraction=0.5], ...) or, as the official code, Action Diff PGD.
  denoisers-half-clean:
    defenses: {none: {}}
    seeds: [1]
    denoisers: {aed: {clean_fraction: 0.5}, vaed: {clean_fraction: 0.5}}
  denoisers-official:
    defenses: {none: {}}
    seeds: [1]
    denoisers: {aed: {attack: action-diff, clean_fraction: 0.5}}
  # The official evaluation scripts never pass --bdr_step, so they attack every agent through BDR(bW = 0.1,
  # floor) (../shared/research/official-code-facts.md, item 7): seed 1's SAC and BDR with that T in place of their own.
  official-eval:
    defenses: {none: {}, bdr: {}}
    seeds: [1]
    test_transforms: [bdr:0.1:floor]
  # The official code's action range: its policy's [-1, 1] went to the environment unscaled, a third of the
  # [-3, 3] force range (rows "(action_range=unit, ...)").
  unit-actions:
    defenses: {none: {}, bdr: {}}
    seeds: [1]
    train: {action_range: unit}
  # Is our eps a stronger attack than the paper's? eps is in the normalizer's std units, and ours freezes the
  # statistics at the end of warm-up, whose random play lets the pendulum fall (velocity stds 0.67 and 1.47).
  # The official code never freezes them (over all of training, mostly balanced play: 0.33-0.41 and 0.60-0.76
  # at the end of these runs, `bench/eps_frame.py RUN`), so its eps 0.3 moves the velocities about half as
  # far. The paper-budget methods trained with `norm_freeze: never` (rows "(norm_freeze=never, ...)"), evaluated
  # in their own final statistics: SAC, BDR, VQ and denoisers at seeds 1-2, SAC, BDR and denoisers at seeds 3-5
  # (4-5 batched as one ensemble); the adaptive attacks and certificates on seeds 1-3.
  official-stats:
    defenses: {none: {}, bdr: {}, vq: {}}
    seeds: [1, 2]
    train: {norm_freeze: never}
    denoisers: [aed, vaed]
  official-stats-seeds:
    defenses: {none: {}, bdr: {}}
    seeds: [3, 4, 5]
    train: {norm_freeze: never}
    denoisers: [aed, vaed]
    ensemble: true
  official-stats-adaptive:
    defenses: {none: {}, bdr: {}, vq: {}}
    seeds: [1, 2]
    train: {norm_freeze: never}
    denoisers: [aed, vaed]
    evaluate: {attacks: [codeword, bin-flip, random-search], threats: [white]}
    certify: {episodes: 10}
  official-stats-seeds-adaptive:
    defenses: {none: {}, bdr: {}}
    seeds: [3]
    train: {norm_freeze: never}
    denoisers: [aed, vaed]
    evaluate: {attacks: [codeword, bin-flip, random-search], threats: [white]}
    certify: {episodes: 10}
