"""Random: a uniform sample from the eps-ball, drawn afresh at every step (the paper's weakest attack)."""

from __future__ import annotations

import torch

from tirl.attacks.base import Attack, Victim, project


class RandomAttack(Attack):
    """s~ = s + U(-eps, eps)^D; seeded so that an evaluation is reproducible."""

    name = "random"

    def __init__(self, eps: float, seed: int | None = None, generator: torch.Generator | None = None):
        super().__init__(eps)
        if generator is None and seed is not None:
            generator = torch.Generator().manual_seed(int(seed))
        self.generator = generator

    def perturb(self, victim: Victim, s: torch.Tensor) -> torch.Tensor:
        noise = torch.rand(s.shape, generator=self.generator, dtype=s.dtype).to(s.device) * 2 - 1  # CPU draws
        return project(s, s + self.eps * noise, self.eps)
