"""What the learned attacks share: running the victim in its environment, naming cache files, options.

`run_episodes` plays lockstep episodes of the deterministic victim tanh(mu(T(s~))) with an optional
state perturbation s -> s~ and action noise; Robust Sarsa uses it to collect the victim's own
transitions and to score its critics, the tests use it to measure attacked returns. Episodes that end
are dropped from the batch, as in the evaluator.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch

from tirl.attacks.base import AttackContext, Victim
from tirl.envs import make_env
from tirl.errors import UsageError
from tirl.normalizer import Normalizer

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


def run_episodes(victim: Victim, normalizer: Normalizer, env_id: str, seeds: list[int],
                 perturb: Perturb | None = None, action_noise: float = 0.0, record: bool = False,
                 generator: torch.Generator | None = None) -> Rollout:
    """One episode per seed, in lockstep: the victim acts on perturb(s), plus N(0, action_noise^2) noise."""
    envs = [make_env(env_id) for _ in seeds]
    obs = [env.reset(seed=seed)[0] for env, seed in zip(envs, seeds)]
    returns = np.zeros(len(seeds))
    live = list(range(len(seeds)))
    parts: list[Transitions] = []
    while live:
        s = torch.as_tensor(normalizer(np.stack([obs[i] for i in live])))
        a = victim.act(perturb(s) if perturb is not None else s)
        if action_noise > 0:
            a = (a + action_noise * torch.randn(a.shape, generator=generator)).clamp(-1.0, 1.0)
        steps = [envs[i].step(a[j].numpy()) for j, i in enumerate(live)]
        for j, i in enumerate(live):
            obs[i], returns[i] = steps[j][0], returns[i] + float(steps[j][1])
        if record:
            parts.append(Transitions(s, a, torch.tensor([float(x[1]) for x in steps]),
                                     torch.as_tensor(normalizer(np.stack([x[0] for x in steps]))),
                                     torch.tensor([float(x[2]) for x in steps])))
        live = [i for j, i in enumerate(live) if not (steps[j][2] or steps[j][3])]
    for env in envs:
        env.close()
    return Rollout(returns, Transitions.cat(parts) if record else None)


def victim_digest(victim: Victim, normalizer: Normalizer) -> str:
    """SHA-256 of the victim's weights and frozen statistics: the identity of the checkpoint attacked."""
    h = hashlib.sha256()
    for prefix, module in (("actor", victim.actor), ("critic", victim.critic), ("transform", victim.transform)):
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


def split_options(options: dict[str, Any], *configs: type) -> list[Any]:
    """Build each frozen dataclass in configs from the options naming its fields; unknown names raise."""
    options, built = dict(options), []
    for config in configs:
        names = {f.name for f in dataclasses.fields(config)}
        built.append(config(**{k: options.pop(k) for k in list(options) if k in names}))
    if options:
        valid = sorted(f.name for config in configs for f in dataclasses.fields(config))
        raise UsageError(f"unknown attack option(s) {sorted(options)}; valid: {', '.join(valid)}")
    return built
