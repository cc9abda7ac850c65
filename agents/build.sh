#!/bin/bash
# The commands that built the shipped demo agents (CPU, 1 torch thread each), in order.
# `tirl export --attack-budget B` carries each agent's chosen RS critics and PA-AD directors of budget B (trained
# and cached by the evaluations below, in each run's attackers/) that `tirl demo` reuses, and nothing for training.
set -euo pipefail

# InvertedPendulum-v5 at the paper's budget (issue 28): 2e5 steps in the official code's frame (normalizer never
# frozen), seed 4. SAC and BDR come from the first grid (runs/grid/results-ip/), VQ (K = 3e5, trained as one
# ensemble with SAC-SA) from the second (~/tirl-runs/paper-budget/), which also fits the SAC run's AE and VAE with
# half the states clean (as the official code does) and evaluates all of them at the full learned-attack budget,
# caching the attackers shipped here; those fits ship as the agent's aed / vaed.
tirl grid run grids/results/inverted-pendulum.yaml --block official-stats-seeds --seeds 4-5 --workers 1 --db results/tirl.db
tirl grid run grids/paper/budget.yaml --block inverted-pendulum --seeds 4 --workers 1 --db results/tirl.db --root ~/tirl-runs
tirl export runs/grid/results-ip/InvertedPendulum-v5-none-s4-cb3e3df8 agents/InvertedPendulum-v5/sac --attack-budget 1 \
  --denoiser 'aed[clean_fraction=0.5]' --denoiser 'vaed[clean_fraction=0.5]'
tirl export runs/grid/results-ip/InvertedPendulum-v5-bdr-s4-f24ae107 agents/InvertedPendulum-v5/bdr --attack-budget 1
tirl export ~/tirl-runs/paper-budget/InvertedPendulum-v5-vq-s4-b039471f agents/InvertedPendulum-v5/vq --attack-budget 1

# Hopper-v5: 1e5 of the paper's 1e6 steps; created through the 5,000 warm-up steps, then trained as one batched
# ensemble (tirl.seeds: each member is the run it would be alone), stopped between sessions and resumed (a resume
# continues bit-identically); VQ at K = 1e5 (a 5e5 codebook alone is 22 MB, over the 30 MB shipping limit).
# The runs lived in ~/tirl-runs/readme (their provenance.json says so).
R=runs/readme
tirl train --env Hopper-v5 --defense none --steps 5000 --threads 1 --out $R/hopper-none
tirl train --env Hopper-v5 --defense bdr --steps 5000 --threads 1 --out $R/hopper-bdr
tirl train --env Hopper-v5 --defense vq --codebook-size 100000 --steps 5000 --threads 1 --out $R/hopper-vq
tirl train --resume $R/hopper-none $R/hopper-bdr $R/hopper-vq --steps 100000 --threads 1
tirl denoiser train $R/hopper-none --kind ae
# the paper's five attacks at the preset eps, at a quarter of the learned attacks' budget: these train the attackers
tirl evaluate $R/hopper-none $R/hopper-bdr $R/hopper-vq --threat both --episodes 5 --attack-budget 0.25
tirl evaluate $R/hopper-none --defense aed --threat both --episodes 5 --attack-budget 0.25
for m in none:sac bdr:bdr vq:vq; do
  tirl export $R/hopper-${m%%:*} agents/Hopper-v5/${m#*:} --attack-budget 0.25
done
