"""Nearest-codeword search on Hopper-v5 states: the Voronoi-cell index vs exact brute force.

A k-means VQ (K codewords, initialised from random-policy states as in training, then --learn
mini-batch k-means steps with dead-codeword restarts that keep the index in step) is queried with
batches of 256 held-out states. Printed side by side in one run: ms per batch for brute force and
for the index, the ms of one k-means step (search + index update), the build time, the exactness
check against brute force, and peak RSS (performance issue, targets 3 and 5).

    python bench/vq_search.py --codebook-sizes 100000 500000
"""

from __future__ import annotations

import argparse
import os
import resource
import time

import numpy as np
import torch

from tirl.envs import make_env
from tirl.transforms import VQ
from tirl.transforms.vq_index import brute_force_nearest


def hopper_states(n: int, seed: int = 0) -> torch.Tensor:
    """n standardized Hopper-v5 states from a uniform random policy."""
    env, rng = make_env("Hopper-v5", seed=seed), np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    out = np.empty((n, env.observation_space.shape[0]), dtype=np.float32)
    for i in range(n):
        out[i] = obs
        obs, _, term, trunc, _ = env.step(rng.uniform(-1, 1, 3).astype(np.float32))
        if term or trunc:
            obs, _ = env.reset()
    x = torch.from_numpy(out)
    return (x - x.mean(0)) / (x.std(0) + 1e-8)


def ms_per_call(fn, min_s: float = 1.0) -> float:
    """Mean wall ms of fn() over at least min_s seconds (after one warm-up call)."""
    fn()
    start, n = time.perf_counter(), 0
    while time.perf_counter() - start < min_s:
        fn()
        n += 1
    return (time.perf_counter() - start) / n * 1000


def measure(K: int, states: torch.Tensor, learn_steps: int, jitter: float, gen: torch.Generator) -> dict[str, float]:
    """Build, train and time one codebook of size K."""
    train, held_out = states[:-2000], states[-2000:]
    vq = VQ(K, states.shape[1], index_min=1)
    vq.initialize(train[:5000])  # as in training: the warm-up states, repeated when K > 5000
    if jitter > 0:  # later in training: every codeword has drifted away from its copies
        vq.codebook.add_(jitter * torch.randn(vq.codebook.shape, generator=gen))
    start = time.perf_counter()
    vq.nearest(train[:1])  # builds the index
    build_s = time.perf_counter() - start
    batch = lambda: train[torch.randint(len(train), (256,), generator=gen)]  # noqa: E731
    start = time.perf_counter()
    for _ in range(learn_steps):
        vq.learn(batch())
    learn_ms = (time.perf_counter() - start) / max(learn_steps, 1) * 1000
    queries = held_out[:256]
    codebook = vq.codebook
    found, exact = vq._synced_index().search(held_out), brute_force_nearest(held_out.double(), codebook.double())
    d = lambda i: ((held_out.double() - codebook.double()[i]) ** 2).sum(1)  # noqa: E731
    return {"K": K, "build_s": build_s, "learn_ms": learn_ms,
            "index_ms": ms_per_call(lambda: vq._synced_index().search(queries)),
            "index_b1_ms": ms_per_call(lambda: vq._synced_index().search(queries[:1]), 0.3),
            "brute_ms": ms_per_call(lambda: brute_force_nearest(queries, codebook), 2.0),
            "exact": float((d(found) <= d(exact) * (1 + 1e-6) + 1e-9).double().mean()),
            "same_index": float((found == exact).double().mean())}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--codebook-sizes", type=int, nargs="+", default=[100_000, 500_000])
    parser.add_argument("--states", type=int, default=30_000, help="random-policy Hopper states to collect")
    parser.add_argument("--learn", type=int, default=400, help="k-means steps (batch 256) before timing")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--jitter", type=float, default=0.0,
                        help="add N(0, jitter^2) to every codeword after initialisation (all distinct)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    states, gen = hopper_states(args.states), torch.Generator().manual_seed(0)
    print(f"Hopper-v5 states, batch 256, codeword jitter {args.jitter}, {args.threads} thread(s), "
          f"load average {os.getloadavg()[0]:.1f}")
    print(f"{'K':>8}{'build s':>9}{'k-means step ms':>17}{'index ms':>10}{'index B=1 ms':>14}{'brute ms':>10}"
          f"{'speed-up':>10}{'exact':>7}{'same id':>9}")
    for K in args.codebook_sizes:
        r = measure(K, states, args.learn, args.jitter, gen)
        print(f"{K:>8}{r['build_s']:>9.1f}{r['learn_ms']:>17.2f}{r['index_ms']:>10.2f}{r['index_b1_ms']:>14.3f}"
              f"{r['brute_ms']:>10.1f}{r['brute_ms'] / r['index_ms']:>9.0f}x{r['exact']:>7.3f}{r['same_index']:>9.3f}")
    print(f"peak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB; "
          f"load average at end {os.getloadavg()[0]:.1f} ('exact': no codeword nearer than the index's, float64)")


if __name__ == "__main__":
    main()
