"""Projected gradient attacks in the l_inf ball: the PGD engine and the paper's Action Diff and Min Q.

Defaults follow the official code: H = 10 steps of size eps/10, uniform random start, sign
gradient, projection after each step. Stronger settings (more steps, restarts, keep-the-best
iterate, objectives on the pre-squash mean) are options, so each agent can be reported under the
strongest setting tried. Both the clean reference and the perturbed side go through `Victim.mean`, so
the threat model decides, in one place, whether the attacker knows T: white-box compares pi(T(s~)) with
pi(T(s)) and differentiates through T; gray-box compares pi(s~) with pi(s), so its objective is 0 at s~ = s.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import torch

from tirl.attacks.base import Attack, Victim, project
from tirl.errors import UsageError
from tirl.transforms.base import straight_through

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
    best, best_val = s.clone(), torch.full(s.shape[:1], -torch.inf, device=s.device)
    for _ in range(config.restarts + 1):
        x = s.clone()
        if config.random_start:
            x = x + (torch.rand(s.shape, generator=generator).to(s.device) * 2 - 1) * eps  # CPU draws on any device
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


class GradientAttack(Attack):
    """An attack found by `pgd_maximize` on an objective of the victim; subclasses define `objective`."""

    def __init__(self, eps: float, steps: int = 10, step_size: float | None = None, random_start: bool = True,
                 restarts: int = 0, keep_best: bool = False, pre_squash: bool = False, seed: int | None = None,
                 generator: torch.Generator | None = None):
        super().__init__(eps)
        if steps < 1:
            raise UsageError(f"PGD steps must be >= 1, got {steps}")
        if restarts < 0:
            raise UsageError(f"PGD restarts must be >= 0, got {restarts}")
        if step_size is not None and not step_size > 0:
            raise UsageError(f"PGD step size must be > 0, got {step_size}")
        self.config = PGDConfig(steps=steps, step_size=step_size, random_start=random_start, restarts=restarts,
                                keep_best=keep_best)
        self.pre_squash = pre_squash
        if generator is None and seed is not None:
            generator = torch.Generator().manual_seed(int(seed))
        self.generator = generator

    def objective(self, victim: Victim, s: torch.Tensor) -> Objective:
        """The per-row value PGD maximizes over s~ in the eps-ball around s."""
        raise NotImplementedError

    def perturb(self, victim: Victim, s: torch.Tensor) -> torch.Tensor:
        return pgd_maximize(self.objective(victim, s), s, self.eps, self.config, self.generator)

    def squash(self, mean: torch.Tensor) -> torch.Tensor:
        """tanh(mu), or mu itself when the objective is taken on the pre-squash mean."""
        return mean if self.pre_squash else torch.tanh(mean)


@torch.no_grad()
def clean_policy(victim: Victim, s: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Pre-squash mean and log-std of the policy on the clean state as the attacker models it (`Victim.mean`):
    pi(.|T(s)) in white-box, pi(.|s) in gray-box, where the attacker does not know T."""
    return victim.mean(s)


def gaussian_kl(mean_p: torch.Tensor, log_std_p: torch.Tensor, mean_q: torch.Tensor,
                log_std_q: torch.Tensor) -> torch.Tensor:
    """KL(N_p || N_q) of diagonal Gaussians, summed over the last (action) dimension."""
    var_ratio = torch.exp(2 * (log_std_p - log_std_q))
    mahalanobis = ((mean_p - mean_q) / log_std_q.exp()) ** 2
    return (log_std_q - log_std_p + 0.5 * (var_ratio + mahalanobis - 1)).sum(-1)


class ActionDiff(GradientAttack):
    """Action Diff (Zhang et al. 2020): max KL(pi(.|s) || pi(.|s~)) of the pre-squash Gaussians (paper).

    objective="mse" is the official code's ||pi_det(s~) - pi_det(s)||^2 with pi_det = tanh(mu)
    (on mu itself with pre_squash; the KL is on the pre-squash Gaussians already). Both have a zero
    gradient at s~ = s when T(s~) = T(s), so without random_start PGD can stay at s.
    """

    name = "action-diff"
    OBJECTIVES = ("kl", "mse")

    def __init__(self, eps: float, objective: str = "kl", **pgd):
        super().__init__(eps, **pgd)
        if objective not in self.OBJECTIVES:
            raise UsageError(f"unknown Action Diff objective {objective!r}; valid: {', '.join(self.OBJECTIVES)}")
        self.kind = objective

    def objective(self, victim: Victim, s: torch.Tensor) -> Objective:
        mean, log_std = clean_policy(victim, s)
        if self.kind == "kl":
            return lambda x: gaussian_kl(mean, log_std, *victim.mean(x))
        target = self.squash(mean)
        return lambda x: ((self.squash(victim.mean(x)[0]) - target) ** 2).sum(-1)


class MinQ(GradientAttack):
    """Min Q (Pattanaik et al. 2018): min over s~ of Q(s, pi_det(s~)) at the clean s with the agent's critics.

    critic="min" uses min(Q_1, Q_2) (SAC's own value); "first" uses Q_1 (official code). With
    pre_squash the critic still sees tanh(mu), but the gradient skips tanh (straight-through), so
    saturated actions keep a signal.
    """

    name = "min-q"
    CRITICS = ("min", "first")

    def __init__(self, eps: float, critic: str = "min", **pgd):
        super().__init__(eps, **pgd)
        if critic not in self.CRITICS:
            raise UsageError(f"unknown Min Q critic {critic!r}; valid: {', '.join(self.CRITICS)}")
        self.critic = critic

    def action(self, mean: torch.Tensor) -> torch.Tensor:
        """tanh(mu), with an identity gradient under pre_squash."""
        return straight_through(mean, torch.tanh(mean)) if self.pre_squash else torch.tanh(mean)

    def objective(self, victim: Victim, s: torch.Tensor) -> Objective:
        def negative_q(x: torch.Tensor) -> torch.Tensor:
            q = victim.q(s, self.action(victim.mean(x)[0]))
            return -(q.min(0).values if self.critic == "min" else q[0])

        return negative_q
