# The paper's main tables (Tables 2-4): five MuJoCo tasks x (SAC, SAC-TIRL-BDR, SAC-TIRL-VQ) x 5 seeds,
# the paper's budgets, bW and K (Table 1 presets), all five attacks at each task's eps, gray- and white-box,
# 50 paired episodes. `tirl grid run grids/paper-main.yaml --workers N` then `tirl report`.
name: paper-main
envs: [Ant-v5, Hopper-v5, Walker2d-v5, InvertedPendulum-v5, Reacher-v5]
defenses:
  none: {}
  bdr: {}          # preset bW per environment
  vq: {}           # preset K per environment
seeds: [1, 2, 3, 4, 5]
train: {}          # preset steps and warm-up per environment
evaluate:
  attacks: [random, action-diff, min-q, robust-sarsa, pa-ad]
  threats: [gray, white]
  episodes: 50     # eps omitted: each environment's preset
