"""Several seeds of one configuration trained in one process as a batched ensemble (`--seeds 1-5`).

Each seed keeps what makes it a run of its own, in a per-seed `Trainer` (tirl.train): environment,
replay buffer, normalizer, numpy RNG stream (warm-up actions, replay sampling), bookkeeping, logs and
run directory. What the seeds share is the arithmetic: one SAC whose weights carry a leading
ensemble dimension acts for all of them in one batched call and updates them in one fused backward
pass on a batch stacked from their own replay buffers. Adam is per-element, so one optimizer over
the stacked weights is E independent optimizers. Each seed starts from the initial weights its
separate run would have (built under its seed), and every evaluation and checkpoint writes each
seed's slice back to its Trainer: each run directory is a normal run to evaluate, export or resume
alone. Not bitwise a separate run for E > 1: the Gaussian noise of all seeds comes from one torch
generator (with one seed it is bitwise the plain Trainer; tests/test_seeds.py).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import torch

from tirl.agent.sac import SAC
from tirl.errors import UsageError
from tirl.run import RunDir, TrainConfig
from tirl.train import Trainer, resume, start, update


def parse_seeds(text: str) -> list[int]:
    """'1-5' or '1,3,7' (or a mix, '1-3,9') as a list of distinct seeds, in order."""
    seeds: list[int] = []
    try:
        for part in text.split(","):
            lo, _, hi = part.strip().partition("-")
            seeds += list(range(int(lo), int(hi) + 1)) if hi else [int(lo)]
    except ValueError:
        raise UsageError(f"--seeds must look like 1-5 or 1,3,7, got {text!r}") from None
    if not seeds or len(set(seeds)) != len(seeds) or min(seeds) < 0:
        raise UsageError(f"--seeds must name distinct seeds >= 0, got {text!r}")
    return seeds


def member_slice(state: dict[str, torch.Tensor], i: int, members: int, shared: tuple[str, ...] = ()) -> dict:
    """Member i's part of an ensemble state: rows [i k, (i + 1) k) of every tensor with k E rows."""
    out = {}
    for key, t in state.items():
        rows = t.shape[0] // members if t.dim() > 0 and not key.startswith(shared) else 0
        out[key] = t[i * rows:(i + 1) * rows].clone() if rows else t.clone()
    return out


def stacked(states: list[dict[str, torch.Tensor]], shared: tuple[str, ...] = ()) -> dict[str, torch.Tensor]:
    """The ensemble state of members' states: every tensor concatenated on its leading dimension."""
    return {key: torch.cat([s[key] for s in states]) if t.dim() > 0 and not key.startswith(shared) else t.clone()
            for key, t in states[0].items()}


def optimizer_slice(state: dict[str, Any], i: int, members: int) -> dict[str, Any]:
    return {"param_groups": state["param_groups"],
            "state": {k: member_slice(v, i, members) for k, v in state["state"].items()}}


def optimizer_stacked(states: list[dict[str, Any]]) -> dict[str, Any]:
    return {"param_groups": states[0]["param_groups"],
            "state": {k: stacked([s["state"][k] for s in states]) for k in states[0]["state"]}}


SHARED = ("transform.",)  # the transformation is one object for all members (BDR: no state)


class SeedEnsemble:
    """E seeds of one config: per-seed Trainers for everything but the networks, one batched SAC."""

    def __init__(self, members: list[Trainer]):
        check_members([m.config for m in members])
        self.members = members
        first = members[0]
        with torch.random.fork_rng():  # its random init is overwritten; the members' RNG streams stay as they are
            self.agent = SAC(first.agent.obs_dim, first.agent.act_dim, first.agent.transform, first.config.sac,
                             ensemble=len(members), bf16=first.agent.bf16)
        self.agent.load_state_dict(stacked([m.agent.state_dict() for m in members], SHARED))
        self.agent.optimizer.load_state_dict(optimizer_stacked([m.agent.optimizer.state_dict() for m in members]))

    def write_back(self) -> None:
        """Copy each member's slice of the networks and optimizer into its own Trainer's agent."""
        state, optimizer, e = self.agent.state_dict(), self.agent.optimizer.state_dict(), len(self.members)
        for i, m in enumerate(self.members):
            m.agent.load_state_dict(member_slice(state, i, e, SHARED))
            m.agent.optimizer.load_state_dict(optimizer_slice(optimizer, i, e))

    def explore(self) -> list:
        """Each member's action: its own uniform warm-up draw, then one batched policy sample for all."""
        first = self.members[0]
        if first.step < first.config.warmup_steps:
            return [m.explore(m.seen) for m in self.members]
        s = torch.cat([m.normalize(m.seen[None]) for m in self.members])
        return list(self.agent.act(s, deterministic=False)[:, 0].numpy())

    def train(self) -> list[dict[str, Any]]:
        """Every member to config.steps in lockstep; one summary per member."""
        first, config = self.members[0], self.members[0].config
        for m in self.members:
            m.begin()
        try:
            while first.step < config.steps:
                for m, action in zip(self.members, self.explore()):
                    m.interact(action)
                if first.step >= config.warmup_steps:
                    metrics = update(self.agent, self.members)
                    for m in self.members:
                        m.metrics = metrics  # the losses are ensemble means
                if first.reads_agent():
                    self.write_back()
                for m in self.members:
                    m.bookkeep(None)
        finally:
            for m in self.members:
                m.close()
        return [{"run": str(m.run.path), **m.summary()} for m in self.members]


def check_members(configs: list[TrainConfig]) -> None:
    """One config but for the seed, and the features a batched ensemble supports."""
    first = configs[0]
    for c in configs[1:]:
        if dataclasses.replace(c, seed=first.seed) != first:
            raise UsageError("runs trained together as one ensemble must share every setting but the seed")
    if len(configs) > 1 and first.defense == "vq":
        raise UsageError("--seeds does not support --defense vq (one codebook per seed); train its seeds apart")
    if len(configs) > 1 and first.atla_steps > 0:
        raise UsageError("--seeds does not support --pa-atla (one adversary per seed); train its seeds apart")


def start_seeds(config: TrainConfig, seeds: list[int], outs: list[Path], progress: bool = True) -> SeedEnsemble:
    """New runs of config, one per seed, in outs (all checked before any is created)."""
    configs = [dataclasses.replace(config, seed=s).resolved() for s in seeds]
    check_members(configs)
    for out in outs:
        if out.exists() and any(out.iterdir()):
            raise UsageError(f"{out} exists and is not empty; choose another --out")
    return SeedEnsemble([start(c, out, progress) for c, out in zip(configs, outs)])


def resume_seeds(paths: list[Path], steps: int | None = None, progress: bool = True) -> SeedEnsemble:
    """Runs trained together (or at the same step), continued together from their newest checkpoints."""
    runs = [RunDir(p) for p in paths]
    configs = [r.config() for r in runs]
    check_members([c if steps is None else dataclasses.replace(c, steps=steps) for c in configs])
    if len({checkpoint_step(r) for r in runs}) > 1:
        raise UsageError("runs at different steps cannot continue as one ensemble; resume them one by one")
    return SeedEnsemble([resume(p, steps, progress) for p in paths])


def checkpoint_step(run: RunDir) -> int:
    """The step of a run's newest checkpoint (0 without one)."""
    latest = run.latest()
    return 0 if latest is None else int(latest.name.removeprefix("step_"))
