# The paper's claims at the paper's budget (issue 28): every method at the Table 1 steps, bW and K, in the
# official code's frame (normalizer statistics never frozen, `norm_freeze: never`) so the numbers compare to the
# paper's Tables 2-4; RS and PA-AD at their full default budget; the paper's five attacks gray- and white-box,
# worst-of (white-box only, the grid plans no gray cell for it), the adaptive searches and the exact
# certificates; 50 paired episodes. A block's methods x seeds train as batched ensembles (tirl.seeds), one per worker.
#   tirl grid run grids/paper/budget.yaml --block NAME [--seeds 1] --workers 2 --db results/tirl.db --root ~/tirl-runs
# On 2 cores one pendulum seed trains as two 2-member ensembles, one per core.
# Order (each stop leaves complete rows): `--block inverted-pendulum --seeds K` for K = 1..5, then reacher the
# same way, then hopper seed by seed; the other blocks when those are done. Runs shared with
# grids/results/*.yaml by config hash are not trained twice, but their evaluations need the run directory.
name: paper-budget
evaluate:
  attacks: [random, action-diff, min-q, robust-sarsa, pa-ad, worst-of]
  threats: [gray, white]
  episodes: 50
  budget: 1.0
train: {norm_freeze: never}
threads: 1
ensemble: true
blocks:
  # InvertedPendulum-v5 and Reacher-v5, 2e5 steps, 5 seeds: SAC, SAC-SA (kappa 0.5), SAC-TIRL-BDR, SAC-TIRL-VQ
  # and the SAC runs' denoisers fitted with half the states clean (the official code's). The pendulum takes
  # seeds 4-8: SAC and BDR at 4-5 are grids/results/inverted-pendulum.yaml's official-stats runs, and the
  # run directories of its seeds 1-3 are gone (an evaluation needs the checkpoint; retraining a run under
  # the same hash would pair episodes of two different agents).
  inverted-pendulum:
    envs: [InvertedPendulum-v5]
    defenses: {none: [{}, {sa_reg: 0.5}], bdr: {}, vq: {}}
    seeds: [4, 5, 6, 7, 8]
    denoisers: {aed: {clean_fraction: 0.5}, vaed: {clean_fraction: 0.5}}
  reacher:
    envs: [Reacher-v5]
    defenses: {none: [{}, {sa_reg: 0.5}], bdr: {}, vq: {}}
    seeds: [1, 2, 3, 4, 5]
    denoisers: {aed: {clean_fraction: 0.5}, vaed: {clean_fraction: 0.5}}
  # Does the official code's unscaled pendulum force (a third of [-3, 3]) explain the rest of the gap?
  inverted-pendulum-unit:
    envs: [InvertedPendulum-v5]
    defenses: {none: {}, bdr: {}}
    seeds: [1, 2, 3, 4, 5]
    train: {norm_freeze: never, action_range: unit}
  # Hopper-v5, 1e6 steps (bW 0.15, K = 5e5), 5 seeds: the methods above, then the warm-up frame for SAC, BDR, VQ.
  hopper:
    envs: [Hopper-v5]
    defenses: {none: [{}, {sa_reg: 0.5}], bdr: {}, vq: {}}
    seeds: [1, 2, 3, 4, 5]
    denoisers: {aed: {clean_fraction: 0.5}, vaed: {clean_fraction: 0.5}}
  hopper-warmup-frame:
    envs: [Hopper-v5]
    defenses: {none: {}, bdr: {}, vq: {}}
    seeds: [1, 2, 3, 4, 5]
    train: {norm_freeze: warmup}
  # Beyond the paper (issue 30): SAC-PA-ATLA with its radius ramped over a quarter of training and warm-started
  # directors (2048 PPO steps every 5000), the sweep's (bench/atla_sweep.py) best setting at 1e4 steps.
  pa-atla:
    envs: [InvertedPendulum-v5]
    defenses: {none: {atla_steps: 2048, atla_every: 5000, atla_ramp: 49750}}
    seeds: [4, 5, 6, 7, 8]
  # Beyond the paper (issue 30, item 3): which of the project's pieces holds the most under the strongest attacks?
  # A first screen at 1e4 steps, one seed, one ensemble: SAC, SA (kappa 1), coarse BDR bins (2 and 4 eps wide, so
  # a perturbation crosses at most one boundary per coordinate) with and without SA, a 64-word VQ with SA; judged
  # by the per-episode worst of worst-of and worst-of-lookahead over 20 episodes.
  defense-search:
    envs: [InvertedPendulum-v5]
    defenses:
      none: [{}, {sa_reg: 1.0}]
      bdr: [{bin_width: 0.6}, {bin_width: 0.6, sa_reg: 1.0}, {bin_width: 1.2, sa_reg: 1.0}]
      vq: {codebook_size: 64, sa_reg: 1.0}
    seeds: [1]
    train: {steps: 10000}
    evaluate: {attacks: [worst-of, worst-of-lookahead], threats: [white], episodes: 20}
  # The adaptive searches and the exact BDR / VQ certificates on the runs above.
  adaptive:
    envs: [InvertedPendulum-v5, Reacher-v5, Hopper-v5]
    defenses: {none: [{}, {sa_reg: 0.5}], bdr: {}, vq: {}}
    seeds: [1, 2, 3, 4, 5]
    denoisers: {aed: {clean_fraction: 0.5}, vaed: {clean_fraction: 0.5}}
    evaluate: {attacks: [codeword, bin-flip, random-search], threats: [white]}
    certify: {episodes: 10}
  # worst-of judged by a 100-step look-ahead through the dynamics (issue 27), where a copy of them exists: the agent
  # unattacked after the judged action, and attacked by Min Q after it (worst-of-rollout).
  lookahead:
    envs: [InvertedPendulum-v5, Hopper-v5]
    defenses: {none: [{}, {sa_reg: 0.5}], bdr: {}, vq: {}}
    seeds: [1, 2, 3, 4, 5]
    denoisers: {aed: {clean_fraction: 0.5}, vaed: {clean_fraction: 0.5}}
    evaluate: {attacks: [worst-of-lookahead, worst-of-rollout], threats: [white]}
  # The ablations at the paper's budget, one seed: bW on Hopper, K on Reacher, return vs eps, gray-box.
  ablation-bw:
    envs: [Hopper-v5]
    defenses: {none: {}, bdr: {bin_width: [0.05, 0.15, 0.3]}}
    seeds: [1]
    evaluate: {attacks: [random, action-diff, min-q], eps: [0.025, 0.05, 0.075, 0.1, 0.15], threats: [gray]}
  ablation-k:
    envs: [Reacher-v5]
    defenses: {none: {}, vq: {codebook_size: [1000, 10000, 100000, 200000]}}
    seeds: [1]
    evaluate: {attacks: [random, action-diff, min-q], eps: [0.25, 0.5, 1.0, 1.5, 2.0], threats: [gray]}
  # Reduced (a third of the paper's 3e6 steps, labelled so): Walker2d-v5 and Ant-v5 at 1e6, SAC, BDR, VQ, 3 seeds.
  larger-tasks:
    envs: [Walker2d-v5, Ant-v5]
    defenses: {none: {}, bdr: {}, vq: {}}
    seeds: [1, 2, 3]
    train: {norm_freeze: never, steps: 1000000}
