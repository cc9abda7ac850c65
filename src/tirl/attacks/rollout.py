"""What the learned attacks share: running the victim in its env, cache file names, PGD options.

`run_episodes` plays lockstep episodes of the deterministic victim tanh(mu(T(s~))) with an optional
state perturbation s -> s~ and action noise; Robust Sarsa uses it to collect the victim's own
transitions and to score its critics, the tests use it to measure attacked returns. Episodes that end
are dropped from the batch, as in the evaluator.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import gymnasium as gym
import numpy as np
import torch

from tirl.attacks.base import AttackContext, Victim
from tirl.attacks.pgd import PGDConfig
from tirl.errors import UsageError
from tirl.normalizer import Normalizer

OU_THETA, OU_DT = 0.15, 0.01  # SA-DDPG's Ornstein-Uhlenbeck exploration noise
Perturb = Callable[[torch.Tensor], torch.Tensor]  # (B, D) standardized states -> the states the agent sees


@dataclass
class Transitions:
    """Standardized (s, a, r, s', terminated) of the victim's own play; a in [-1, 1]."""

    s: torch.Tensor
    a: torch.Tensor
    r: torch.Tensor
    s2: torch.Tensor
    terminated: torch.Tensor

    def __len__(self) -> int:
        return self.s.shape[0]

    @staticmethod
    def cat(parts: list["Transitions"]) -> "Transitions":
        return Transitions(*(torch.cat([getattr(p, f) for p in parts]) for f in ("s", "a", "r", "s2", "terminated")))


@dataclass
class Rollout:
    """Per-episode returns and, when recorded, the transitions."""

    returns: np.ndarray
    transitions: Transitions | None = None


def run_episodes(victim: Victim, context: AttackContext, seeds: list[int],
                 perturb: Perturb | None = None, action_noise: float = 0.0, record: bool = False,
                 generator: torch.Generator | None = None, envs: list[gym.Env] | None = None,
                 stochastic: bool = False) -> Rollout:
    """One episode per seed, in lockstep: the victim acts on perturb(s), plus Ornstein-Uhlenbeck noise.

    The victim acts deterministically, tanh(mu(T(s~))), or with `stochastic` samples its own policy.

    The noise is SA-DDPG's exploration for Robust Sarsa data: sigma = action_noise, theta 0.15, dt 0.01,
    started at 0 each episode; its slow drift (time constant ~670 steps) makes the victim fail sometimes.

    `envs` (at least one per seed) lets a caller reuse environments across calls; they stay open.
    """
    owned = envs is None
    normalizer = context.normalizer
    envs = [context.make_env() for _ in seeds] if owned else envs[:len(seeds)]
    obs = [env.reset(seed=seed)[0] for env, seed in zip(envs, seeds)]
    returns = np.zeros(len(seeds))
    live = list(range(len(seeds)))
    parts: list[Transitions] = []
    noise = torch.zeros(len(seeds), victim.actor.act_dim, device=victim.device)
    while live:
        s = torch.as_tensor(normalizer(np.stack([obs[i] for i in live])), device=victim.device)
        a = act(victim, perturb(s) if perturb is not None else s, stochastic, generator)
        if action_noise > 0:
            drift = -OU_THETA * OU_DT * noise[live]
            noise[live] += drift + action_noise * OU_DT ** 0.5 * torch.randn(a.shape, generator=generator).to(a.device)
            a = (a + noise[live]).clamp(-1.0, 1.0)
        actions = a.cpu().numpy()
        steps = [envs[i].step(actions[j]) for j, i in enumerate(live)]
        for j, i in enumerate(live):
            obs[i], returns[i] = steps[j][0], returns[i] + float(steps[j][1])
        if record:
            parts.append(Transitions(s, a, torch.tensor([float(x[1]) for x in steps], device=s.device),
                                     torch.as_tensor(normalizer(np.stack([x[0] for x in steps])), device=s.device),
                                     torch.tensor([float(x[2]) for x in steps], device=s.device)))
        live = [i for j, i in enumerate(live) if not (steps[j][2] or steps[j][3])]
    if owned:
        for env in envs:
            env.close()
    return Rollout(returns, Transitions.cat(parts) if record else None)


@torch.no_grad()
def act(victim: Victim, s: torch.Tensor, stochastic: bool, generator: torch.Generator | None) -> torch.Tensor:
    """The agent's action on s: tanh(mu(T(s))), or a sample tanh(mu + sigma n) of its policy."""
    if not stochastic:
        return victim.act(s)
    mean, log_std = victim.actor(victim.transform(s).unsqueeze(0))
    return torch.tanh(mean + log_std.exp() * torch.randn(mean.shape, generator=generator).to(mean.device))[0]


def victim_digest(victim: Victim, normalizer: Normalizer) -> str:
    """SHA-256 of the victim's modules, weights and frozen statistics: the identity of what is attacked."""
    h = hashlib.sha256()
    for prefix, module in (("actor", victim.actor), ("critic", victim.critic), ("transform", victim.transform)):
        h.update(f"{prefix}={module!r}".encode())
        for name, tensor in sorted(module.state_dict().items()):
            h.update(f"{prefix}.{name}".encode())
            h.update(tensor.detach().cpu().contiguous().numpy().tobytes())
    h.update(np.ascontiguousarray(normalizer.mean).tobytes())
    h.update(np.ascontiguousarray(normalizer.std).tobytes())
    return h.hexdigest()


def cache_file(context: AttackContext, kind: str, key: dict[str, Any]) -> Path | None:
    """context.cache_dir/<kind>-<hash of key>.pt, or None when caching is off."""
    if context.cache_dir is None:
        return None
    try:
        text = json.dumps(key, sort_keys=True)
    except TypeError as e:
        raise UsageError(f"{kind} cache key is not JSON-serializable ({e})") from None
    return Path(context.cache_dir) / f"{kind}-{hashlib.sha256(text.encode()).hexdigest()[:16]}.pt"


def pgd_settings(steps: int, step_size: float | None, random_start: bool, restarts: int,
                 keep_best: bool) -> PGDConfig:
    """The PGD options every gradient attack accepts, validated."""
    if int(steps) < 1:
        raise UsageError(f"PGD steps must be >= 1, got {steps}")
    if int(restarts) < 0:
        raise UsageError(f"PGD restarts must be >= 0, got {restarts}")
    if step_size is not None and not float(step_size) > 0:
        raise UsageError(f"PGD step size must be > 0, got {step_size}")
    return PGDConfig(steps=int(steps), step_size=None if step_size is None else float(step_size),
                     random_start=bool(random_start), restarts=int(restarts), keep_best=bool(keep_best))


def seeded(seed: int | None) -> torch.Generator | None:
    """A generator for the attack's own random draws (PGD random starts), or None for the global one."""
    return None if seed is None else torch.Generator().manual_seed(int(seed))
