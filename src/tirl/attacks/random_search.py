"""Random search in the eps-ball: a gradient-free attack on any transformation (a gradient-masking check).

Iteration 0 proposes uniform points of the ball and random corners; later iterations resample a
random subset of the best point's coordinates (to a corner value or uniformly), the subset
shrinking from about half the coordinates to one, as Square Attack does for l_inf (Andriushchenko et al.
2020). Every proposal is scored through the agent's real pipeline (T included), and each row keeps
its best point, starting from s itself, so the attack never does better for the agent than no attack.
"""

from __future__ import annotations

import torch

from tirl.attacks.base import Victim, project
from tirl.attacks.search import SearchAttack
from tirl.errors import UsageError


class RandomSearch(SearchAttack):
    """`iterations` rounds of `samples` proposals per state, minimizing Q (or maximizing the action change)."""

    name = "random-search"

    def __init__(self, eps: float, objective: str = "min-q", samples: int = 32, iterations: int = 10,
                 seed: int | None = None, generator: torch.Generator | None = None):
        super().__init__(eps, objective)
        if samples < 1 or iterations < 1:
            raise UsageError(f"random-search samples and iterations must be >= 1, got {samples}, {iterations}")
        self.samples, self.iterations = int(samples), int(iterations)
        if generator is None and seed is not None:
            generator = torch.Generator().manual_seed(int(seed))
        self.generator = generator

    def perturb(self, victim: Victim, s: torch.Tensor) -> torch.Tensor:
        best = s.clone()
        best_score = self.clean_score(victim, s)
        for it in range(self.iterations):
            proposals = project(s[:, None], self.propose(s, best, it), self.eps)
            scores = self.score(victim, s, proposals)
            value, pick = scores.min(1)
            better = value < best_score
            best = torch.where(better[:, None], proposals[torch.arange(s.shape[0], device=s.device), pick], best)
            best_score = torch.where(better, value, best_score)
        return best

    def propose(self, s: torch.Tensor, best: torch.Tensor, iteration: int) -> torch.Tensor:
        """(B, samples, D) candidates: fresh ones at iteration 0, then coordinate resamples of the best (drawn on
        the CPU, so a seed gives the same candidates on any device)."""
        shape = (s.shape[0], self.samples, s.shape[1])
        uniform = (torch.rand(shape, generator=self.generator, dtype=s.dtype) * 2 - 1) * self.eps
        corner = torch.sign(torch.rand(shape, generator=self.generator, dtype=s.dtype) - 0.5) * self.eps
        use_corner = torch.rand(shape[:2] + (1,), generator=self.generator) < 0.5
        fresh = s[:, None] + torch.where(use_corner, corner, uniform).to(s.device)
        if iteration == 0:
            return fresh
        fraction = 0.5 * (1 - iteration / self.iterations)
        resample = torch.rand(shape, generator=self.generator) < fraction
        one = torch.randint(s.shape[1], shape[:2], generator=self.generator)
        resample |= torch.nn.functional.one_hot(one, s.shape[1]).bool()  # at least one coordinate moves
        return torch.where(resample.to(s.device), fresh, best[:, None])
