"""The exact VQ certificate on an evaluation batch: the early-exit search vs the full pruned pass.

An attacked evaluation of a VQ agent tallies, at every step, which of its lockstep episodes' states are
certified at the attack's eps (`tirl.certify.certified`). A k-means VQ (K codewords initialised from 5,000
random-policy Hopper-v5 states, as in training, so most start as repeats, then --learn mini-batch k-means
steps) is asked about batches of 50 held-out states; printed side by side in one run per eps: ms per batch
of the full pruned pass over all K codewords, ms of `certified` (a state leaves its search over K, in
doubling chunks, at the first codeword that flips it within eps), whether the verdicts agree, and the
certified fraction.

    python bench/vq_certificate.py --codebook-sizes 200000 --eps 0 0.025 0.075 0.3 1.0
"""

from __future__ import annotations

import argparse
import os

import torch
from vq_search import hopper_states, ms_per_call

from tirl.certify import certified, vq_flip_radii
from tirl.transforms import VQ


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--codebook-sizes", type=int, nargs="+", default=[200_000])
    parser.add_argument("--eps", type=float, nargs="+", default=[0.0, 0.025, 0.075, 0.3, 1.0])
    parser.add_argument("--states", type=int, default=30_000, help="random-policy Hopper states to collect")
    parser.add_argument("--learn", type=int, default=400, help="k-means steps (batch 256) before timing")
    parser.add_argument("--batch", type=int, default=50, help="states per call (an evaluation's episodes)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    states, gen = hopper_states(args.states), torch.Generator().manual_seed(0)
    train, queries = states[:-args.batch], states[-args.batch:]
    print(f"Hopper-v5 states, batch {args.batch}, 1 thread, load average {os.getloadavg()[0]:.1f}")
    print(f"{'K':>8}{'eps':>7}{'full pass ms':>14}{'certified ms':>14}{'speed-up':>10}{'agree':>7}{'certified':>11}")
    for K in args.codebook_sizes:
        vq = VQ(K, states.shape[1])
        vq.initialize(train[:5000])
        for _ in range(args.learn):
            vq.learn(train[torch.randint(len(train), (256,), generator=gen)])
        for eps in args.eps:
            full = lambda: vq_flip_radii(vq, queries, 1, eps)[0][:, 0] > eps  # noqa: E731
            verdict = certified(vq, queries, eps)
            full_ms, ms = ms_per_call(full, 2.0), ms_per_call(lambda: certified(vq, queries, eps), 2.0)
            print(f"{K:>8}{eps:>7g}{full_ms:>14.1f}{ms:>14.1f}{full_ms / ms:>9.1f}x"
                  f"{str(bool(torch.equal(verdict, full()))):>7}{float(verdict.double().mean()):>11.2f}")
    print(f"load average at end {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
