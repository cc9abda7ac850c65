# A tiny grid for tests: InvertedPendulum, 2 defenses x 2 seeds, a few hundred steps, 2 cheap attacks.
name: tiny
envs: [InvertedPendulum-v5]
defenses:
  none: {}
  bdr: {bin_width: 0.05}
seeds: [0, 1]
train:
  steps: 200
  warmup_steps: 150
  eval_every: 200
  eval_episodes: 1
  checkpoint_every: 100
  replay_size: 1000
  sac: {hidden: [32, 32], batch_size: 32}
evaluate:
  attacks: [random, action-diff]
  eps: [0.3]
  threats: [gray]
  episodes: 2
  max_steps: 40
  options: {steps: 3}
threads: 1
