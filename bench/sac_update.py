"""One SAC update at Hopper-v5 shapes (obs 11, act 3, batch 256, 256-256 networks), 1 torch thread: CPU time
per update of tirl's update against variants, interleaved in one process, and a torch.profiler table.

Variants, each on its own agent built from the same seed and fed the same batches:
  tirl       SAC.update as shipped (in-place ReLU, one-output heads as a product and a sum, fused Adam,
             foreach Polyak, no host syncs)
  relu-copy  the same with an out-of-place ReLU (tirl before issue 26.2)
  head-bmm   the same with the critics' one-output heads as a batched GEMM (tirl before 2026-12-22)
  compiled   torch.compile (inductor, CPU) of SAC.update (--compile; tens of seconds to compile)
CPU seconds (time.process_time) rather than wall time, so the ratios hold on a loaded machine.

    python bench/sac_update.py --members 1 5 --rounds 8
    python bench/sac_update.py --members 1 --compile
    python bench/sac_update.py --members 1 --profile
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from typing import Callable

import torch

from tirl.agent import networks
from tirl.agent.sac import SAC
from tirl.transforms import Identity

OBS, ACT, BATCH = 11, 3, 256


def relu_copy_forward(self: networks.EnsembleMLP, x: torch.Tensor, detach: bool = False,
                      members: torch.Tensor | None = None) -> torch.Tensor:
    """EnsembleMLP.forward with the ReLU out of place (a second activation buffer per layer)."""
    for layer in self.layers[:-1]:
        x = torch.relu(layer(x, detach, members))
    return self.layers[-1](x, detach, members)


def head_bmm_forward(self: networks.EnsembleLinear, x: torch.Tensor, detach: bool = False,
                     members: torch.Tensor | None = None) -> torch.Tensor:
    """EnsembleLinear.forward with every layer, one-output heads included, as one batched GEMM."""
    w, b = (self.weight.detach(), self.bias.detach()) if detach else (self.weight, self.bias)
    if members is not None:
        w, b = w[members], b[members]
    return torch.baddbmm(b, x, w)


Patches = dict[tuple[type, str], Callable]


def agent(members: int) -> SAC:
    """A fresh SAC for `members` ensemble members, always from seed 0."""
    torch.manual_seed(0)
    return SAC(OBS, ACT, Identity(), ensemble=members)


def batches(members: int, n: int = 8) -> list[tuple[torch.Tensor, ...]]:
    """n random replay batches (s, a, r, s2, terminated) of shape (E, B, .)."""
    g = torch.Generator().manual_seed(1)
    return [(torch.randn(members, BATCH, OBS, generator=g), torch.rand(members, BATCH, ACT, generator=g) * 2 - 1,
             torch.randn(members, BATCH, generator=g), torch.randn(members, BATCH, OBS, generator=g),
             (torch.rand(members, BATCH, generator=g) < 0.01).float()) for _ in range(n)]


def variants(members: int, compiled: bool) -> dict[str, tuple[Callable, Patches]]:
    """Each variant's update function and the methods it replaces while it runs ({}: as shipped)."""
    out: dict[str, tuple[Callable, Patches]] = {
        "tirl": (agent(members).update, {}),
        "relu-copy": (agent(members).update, {(networks.EnsembleMLP, "forward"): relu_copy_forward}),
        "head-bmm": (agent(members).update, {(networks.EnsembleLinear, "forward"): head_bmm_forward})}
    if compiled:
        out["compiled"] = (torch.compile(agent(members).update), {})
    return out


def cpu_ms(update: Callable, data: list, patches: Patches, n: int) -> float:
    """CPU milliseconds per update over n updates, with the patched methods in place."""
    shipped = {key: getattr(*key) for key in patches}
    for (cls, name), fn in patches.items():
        setattr(cls, name, fn)
    try:
        update(*data[0])
        t0 = time.process_time()
        for i in range(n):
            update(*data[i % len(data)])
        return 1000 * (time.process_time() - t0) / n
    finally:
        for (cls, name), fn in shipped.items():
            setattr(cls, name, fn)


def compare(members: int, rounds: int, n: int, compiled: bool) -> None:
    """Interleaved rounds of every variant; median and best CPU ms per update, ratio to tirl."""
    data, todo = batches(members), variants(members, compiled)
    for update, patches in todo.values():  # warm-up (and compilation) outside the timed rounds
        cpu_ms(update, data, patches, 3)
    times: dict[str, list[float]] = {name: [] for name in todo}
    for _ in range(rounds):
        for name, (update, patches) in todo.items():
            times[name].append(cpu_ms(update, data, patches, n))
    base = statistics.median(times["tirl"])
    for name, ts in times.items():
        print(f"E={members:<3} {name:<10} median {statistics.median(ts):7.2f} ms  best {min(ts):7.2f} ms  "
              f"{statistics.median(ts) / base:5.2f}x of tirl")


def profile(members: int, n: int) -> None:
    """torch.profiler table of n updates, ops by self CPU time."""
    from torch.profiler import ProfilerActivity
    from torch.profiler import profile as record

    update, data = agent(members).update, batches(members)
    cpu_ms(update, data, {}, 5)
    with record(activities=[ProfilerActivity.CPU]) as prof:
        cpu_ms(update, data, {}, n)
    print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=25))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--members", type=int, nargs="+", default=[1, 5], help="ensemble sizes E")
    p.add_argument("--rounds", type=int, default=8, help="interleaved rounds per variant")
    p.add_argument("--updates", type=int, default=20, help="updates per round")
    p.add_argument("--compile", action="store_true", help="also time torch.compile(SAC.update)")
    p.add_argument("--profile", action="store_true", help="print a torch.profiler table instead")
    args = p.parse_args()
    torch.set_num_threads(1)
    print(f"1 thread, batch {BATCH}, Hopper shapes; load {os.getloadavg()[0]:.1f}; CPU ms per update (process_time)")
    for e in args.members:
        if args.profile:
            profile(e, args.updates)
        else:
            compare(e, args.rounds, args.updates, args.compile)
    print(f"load at end {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
