# The paper's Tables 2 (gray-box) and 3 (white-box): five MuJoCo tasks x (SAC, SAC-TIRL-BDR, SAC-TIRL-VQ) x 5
# seeds at the paper's budgets, bW and K (the Table 1 presets), all five attacks at each task's eps, gray- and
# white-box (one evaluation job serves both tables), 50 paired episodes. Not run here (about a day per
# 1e6-step run on 2 cores); the Table 1-budget runs RESULTS.md reports share its training jobs.
#   tirl grid run grids/paper/tables-2-3.yaml --workers N [--backend ray] [--db tirl.db], then `tirl report --paper`.
#
# The grid file this one replaced (git history before this file), reproduced by (with the options above):
#   paper-main.yaml                     tirl grid run grids/paper/tables-2-3.yaml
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
