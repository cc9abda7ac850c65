# Every result RESULTS.md reports, in one command (the union of the four files' blocks, named FILE/BLOCK,
# e.g. `--block reacher/adaptive`):
#   tirl grid run grids/results/all.yaml --workers 2 --db results/tirl.db --root runs/grid
# then `tirl report --db results/tirl.db --paper --out results/`.
name: results
include: [inverted-pendulum.yaml, reacher.yaml, hopper.yaml, larger-tasks.yaml]
