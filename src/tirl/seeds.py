"""Several runs trained in one process as a batched ensemble: the seeds of one config (`--seeds 1-5`), or
runs of different defenses and settings (SAC, BDR at several bW, VQ at several K, SA kappa) that share
network shapes and step budget (`SHARED`), e.g. one environment's methods x seeds in a grid.

Each member keeps what makes it a run of its own, in a per-run `Trainer` (tirl.train): environment,
replay buffer, normalizer, transformation (a VQ codebook and its search index are the member's own
objects, learned on its own batch), numpy RNG stream (warm-up actions, replay sampling),
bookkeeping, logs and run directory. What the members share is the arithmetic: one SAC whose weights
carry a leading ensemble dimension acts for all of them in one batched call (each member's T on its
slice, tirl.transforms.members) and updates them in one fused backward pass on a batch stacked from
their own replay buffers. Adam is per-element, so one optimizer over the stacked weights is E
independent optimizers. Each member starts from the initial weights its separate run would have
(built under its seed), and every evaluation and checkpoint writes the member's slice back to its
Trainer: each run directory is a normal run to evaluate, export or resume alone. Not bitwise a
separate run for E > 1: the Gaussian noise of all members comes from one torch generator (with one
member it is bitwise the plain Trainer; tests/test_seeds.py).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import torch

from tirl.agent.sac import SAC
from tirl.errors import UsageError
from tirl.run import RunDir, TrainConfig
from tirl.train import CPU, Trainer, resume, start, update, validate
from tirl.transforms.members import MemberTransforms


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


def member_slice(state: dict[str, torch.Tensor], i: int, members: int) -> dict:
    """Member i's part of an ensemble state: rows [i k, (i + 1) k) of every tensor with k E rows."""
    out = {}
    for key, t in state.items():
        rows = t.shape[0] // members if t.dim() > 0 else 0
        out[key] = t[i * rows:(i + 1) * rows].clone() if rows else t.clone()
    return out


def stacked(states: list[dict[str, torch.Tensor]]) -> dict[str, torch.Tensor]:
    """The ensemble state of members' states: every tensor concatenated on its leading dimension."""
    return {key: torch.cat([s[key] for s in states]) if t.dim() > 0 else t.clone() for key, t in states[0].items()}


def networks(agent: SAC) -> dict[str, torch.Tensor]:
    """The agent's networks and temperature: its state without the transformation's (each member keeps its own)."""
    return {k: v for k, v in agent.state_dict().items() if not k.startswith("transform.")}


def load_networks(agent: SAC, state: dict[str, torch.Tensor]) -> None:
    """Load networks(agent)'s keys, leaving the transformation untouched (a VQ index stays in step)."""
    result = agent.load_state_dict(state, strict=False)
    assert not result.unexpected_keys and all(k.startswith("transform.") for k in result.missing_keys), result


def optimizer_slice(state: dict[str, Any], i: int, members: int, nets: int, own: list[int]) -> dict[str, Any]:
    """Member i's Adam state: its rows of the networks' stacked parameters, then its transformation's own ones
    (own[j]: member j's count, in order after the networks')."""
    first = nets + sum(own[:i])
    moments = state["state"]
    out = {k: member_slice(moments[k], i, members) for k in range(nets) if k in moments}
    out.update({nets + j: moments[first + j] for j in range(own[i]) if first + j in moments})
    return {"param_groups": [{**g, "params": list(range(nets + own[i]))} for g in state["param_groups"]],
            "state": out}


def optimizer_stacked(states: list[dict[str, Any]], nets: int) -> dict[str, Any]:
    """The ensemble's Adam state of members' states: the networks' stacked, the transformations' in turn."""
    moments = {k: stacked([s["state"][k] for s in states]) for k in range(nets) if k in states[0]["state"]}
    total = nets
    for s in states:
        own = len(s["param_groups"][0]["params"]) - nets
        moments.update({total + j: s["state"][nets + j] for j in range(own) if nets + j in s["state"]})
        total += own
    return {"param_groups": [{**g, "params": list(range(total))} for g in states[0]["param_groups"]],
            "state": moments}


class SeedEnsemble:
    """E runs, one per-run Trainer each for everything but the networks, one batched SAC for all; each
    member's transformation (its own object) acts on its slice of the batch."""

    def __init__(self, members: list[Trainer]):
        check_members([m.config for m in members])
        self.members = members
        first = members[0]
        transform = MemberTransforms([m.agent.transform for m in members])
        with torch.random.fork_rng():  # its random init is overwritten; the members' RNG streams stay as they are
            self.agent = SAC(first.agent.obs_dim, first.agent.act_dim, transform, first.config.sac,
                             ensemble=len(members), bf16=first.agent.bf16).to(first.device)
        self.nets = len(self.agent.optimizer.param_groups[0]["params"]) - len(list(transform.parameters()))
        self.own = [len(list(m.agent.transform.parameters())) for m in members]
        load_networks(self.agent, stacked([networks(m.agent) for m in members]))
        self.agent.optimizer.load_state_dict(
            optimizer_stacked([m.agent.optimizer.state_dict() for m in members], self.nets))

    def write_back(self, which: list[Trainer]) -> None:
        """Copy these members' slices of the networks and optimizer into their own Trainers' agents."""
        state, optimizer, e = networks(self.agent), self.agent.optimizer.state_dict(), len(self.members)
        for i, m in enumerate(self.members):
            if m in which:
                load_networks(m.agent, member_slice(state, i, e))
                m.agent.optimizer.load_state_dict(optimizer_slice(optimizer, i, e, self.nets, self.own))

    def explore(self) -> list:
        """Each member's action: its own uniform warm-up draw, then one batched policy sample for all."""
        first = self.members[0]
        if first.step < first.config.warmup_steps:
            return [m.explore(m.seen) for m in self.members]
        s = torch.cat([m.normalize(m.seen[None]) for m in self.members])
        return list(self.agent.act(s, deterministic=False)[:, 0].cpu().numpy())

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
                    for m, metrics in zip(self.members, update(self.agent, self.members)):
                        m.metrics = metrics
                reading = [m for m in self.members if m.reads_agent()]
                if reading:
                    self.write_back(reading)
                for m in self.members:
                    m.bookkeep(None)
        finally:
            for m in self.members:
                m.close()
        return [{"run": str(m.run.path), **m.summary()} for m in self.members]


SHARED = ("env_id", "steps", "warmup_steps", "precision", "origin", "sac")  # one network shape, batch and lockstep


def check_members(configs: list[TrainConfig]) -> None:
    """Members may differ in seed, defense and its settings, SA and evaluation settings, but share the network
    shapes and the lockstep (SHARED), SA members their PGD steps; no PA-ATLA (one adversary per run)."""
    first = configs[0]
    for c in configs[1:]:
        differing = [key for key in SHARED if getattr(c, key) != getattr(first, key)]
        if differing:
            raise UsageError("runs trained together as one ensemble must share " + ", ".join(SHARED) +
                             f"; these differ: {', '.join(differing)}")
    if len(configs) > 1 and any(c.atla_steps > 0 for c in configs):
        raise UsageError("--seeds does not support --pa-atla (one adversary per seed); train its seeds apart")
    if len({c.sa_steps for c in configs if c.sa_reg > 0}) > 1:
        raise UsageError("SA runs trained together as one ensemble must share --sa-steps")


def ensemble_key(config: TrainConfig) -> dict[str, Any] | None:
    """What runs that can train as one ensemble share (SHARED and the SA PGD steps), for a grid to group its
    runs by; None for a run that trains alone (PA-ATLA)."""
    if config.atla_steps > 0:
        return None
    values = config.to_json()
    return {key: values[key] for key in (*SHARED, "sa_steps")}


def start_seeds(config: TrainConfig, seeds: list[int], outs: list[Path], progress: bool = True,
                device: torch.device = CPU) -> SeedEnsemble:
    """New runs of config, one per seed, in outs (all checked before any is created)."""
    return start_ensemble([dataclasses.replace(config, seed=s) for s in seeds], outs, progress, device)


def start_ensemble(configs: list[TrainConfig], outs: list[Path], progress: bool = True,
                   device: torch.device = CPU) -> SeedEnsemble:
    """New runs of configs (seeds, defenses, SA settings that share SHARED), one in each of outs, trained
    together on device (all checked before any is created)."""
    configs = [c.resolved() for c in configs]
    check_members(configs)
    for c in configs:
        validate(c)
    for out in outs:
        if out.exists() and any(out.iterdir()):
            raise UsageError(f"{out} exists and is not empty; choose another --out")
    return SeedEnsemble([start(c, out, progress, device) for c, out in zip(configs, outs)])


def resume_seeds(paths: list[Path], steps: int | None = None, progress: bool = True,
                 device: torch.device = CPU) -> SeedEnsemble:
    """Runs trained together (or at the same step), continued together from their newest checkpoints."""
    runs = [RunDir(p) for p in paths]
    configs = [r.config() for r in runs]
    check_members([c if steps is None else dataclasses.replace(c, steps=steps) for c in configs])
    if len({checkpoint_step(r) for r in runs}) > 1:
        raise UsageError("runs at different steps cannot continue as one ensemble; resume them one by one")
    return SeedEnsemble([resume(p, steps, progress, device) for p in paths])


def checkpoint_step(run: RunDir) -> int:
    """The step of a run's newest checkpoint (0 without one)."""
    latest = run.latest()
    return 0 if latest is None else int(latest.name.removeprefix("step_"))
