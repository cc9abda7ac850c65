"""Projected gradient attacks in the l_inf ball: the PGD engine shared by every gradient attack.

Defaults follow the official code: H = 10 steps of size eps/10, uniform random start, sign
gradient, projection after each step. Stronger settings (more steps, restarts, keep-the-best
iterate) are options, so each agent can be reported under the strongest setting tried.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import torch

from tirl.attacks.base import project

Objective = Callable[[torch.Tensor], torch.Tensor]  # (B, D) states -> (B,) values to maximize


@dataclass(frozen=True)
class PGDConfig:
    """PGD settings; step_size None means eps / steps."""

    steps: int = 10
    step_size: float | None = None
    random_start: bool = True
    restarts: int = 0
    keep_best: bool = False
    sign: bool = True


def pgd_maximize(objective: Objective, s: torch.Tensor, eps: float, config: PGDConfig = PGDConfig(),
                 generator: torch.Generator | None = None) -> torch.Tensor:
    """argmax over the eps-ball of objective, per row, by projected (sign-)gradient ascent.

    With restarts or keep_best, every iterate is scored and each row keeps its best one.
    """
    s = s.detach()
    step = config.step_size if config.step_size is not None else eps / max(config.steps, 1)
    track = config.keep_best or config.restarts > 0
    best, best_val = s.clone(), torch.full(s.shape[:1], -torch.inf)
    for _ in range(config.restarts + 1):
        x = s.clone()
        if config.random_start:
            x = x + (torch.rand(s.shape, generator=generator) * 2 - 1) * eps
        for _ in range(config.steps):
            x.requires_grad_(True)
            value = objective(x)
            (grad,) = torch.autograd.grad(value.sum(), x)
            if track:
                best, best_val = _keep_better(best, best_val, x.detach(), value.detach())
            direction = grad.sign() if config.sign else grad / grad.flatten(1).norm(dim=1).clamp_min(1e-12)[:, None]
            x = project(s, x.detach() + step * direction, eps)
        if not track:
            return x
        with torch.no_grad():
            best, best_val = _keep_better(best, best_val, x, objective(x))
    return best


def _keep_better(best: torch.Tensor, best_val: torch.Tensor, x: torch.Tensor,
                 value: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    better = value > best_val
    return torch.where(better[:, None], x, best), torch.where(better, value, best_val)
