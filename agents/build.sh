#!/bin/bash
# The commands that built the shipped demo agents (CPU, 1 torch thread each), in order.
# Runs live in runs/readme/; the evaluations also train and cache the RS critics and PA-AD directors
# (in each run's attackers/) that `tirl demo` reuses; `tirl export` copies only what evaluation needs.
# Steps below the paper's budgets: the machine time this project had (see README, Results).
set -euo pipefail
R=runs/readme  # the 1e5-step Hopper runs of this build lived in ~/tirl-runs/readme (their provenance.json says so)

# InvertedPendulum-v5: SAC ran --steps 50000, was stopped at 30k and resumed to 2e5; BDR stopped at 30k, VQ at 10k
tirl train --env InvertedPendulum-v5 --defense none --steps 50000 --threads 1 --out $R/ip-none
tirl train --resume $R/ip-none --steps 200000 --threads 1
tirl train --env InvertedPendulum-v5 --defense bdr --steps 30000 --threads 1 --out $R/ip-bdr
tirl train --env InvertedPendulum-v5 --defense vq --codebook-size 10000 --steps 10000 --threads 1 --out $R/ip-vq
tirl denoiser train $R/ip-none --kind ae
tirl denoiser train $R/ip-none --kind vae

# Hopper-v5: 1e5 of the paper's 1e6 steps; created through the 5,000 warm-up steps, then trained as one batched
# ensemble (tirl.seeds: each member is the run it would be alone), stopped between sessions and resumed (a resume
# continues bit-identically); VQ at K = 1e5 (a 5e5 codebook alone is 22 MB, over the 30 MB shipping limit)
tirl train --env Hopper-v5 --defense none --steps 5000 --threads 1 --out $R/hopper-none
tirl train --env Hopper-v5 --defense bdr --steps 5000 --threads 1 --out $R/hopper-bdr
tirl train --env Hopper-v5 --defense vq --codebook-size 100000 --steps 5000 --threads 1 --out $R/hopper-vq
tirl train --resume $R/hopper-none $R/hopper-bdr $R/hopper-vq --steps 100000 --threads 1
tirl denoiser train $R/hopper-none --kind ae

# The paper's five attacks at the preset eps: these train the attackers the demo ships
tirl evaluate $R/ip-none --threat both --episodes 20
tirl evaluate $R/ip-bdr $R/ip-vq --threat both --episodes 20
tirl evaluate $R/ip-none --defense aed --threat both --episodes 20
tirl evaluate $R/hopper-none $R/hopper-bdr $R/hopper-vq --threat both --episodes 5 --attack-budget 0.25
tirl evaluate $R/hopper-none --defense aed --threat both --episodes 5 --attack-budget 0.25

for env in ip:InvertedPendulum-v5 hopper:Hopper-v5; do
  for m in none:sac bdr:bdr vq:vq; do
    tirl export $R/${env%%:*}-${m%%:*} agents/${env#*:}/${m#*:}
  done
done
