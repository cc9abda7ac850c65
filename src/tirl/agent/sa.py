"""The state-adversarial (SA) regularizer of Zhang et al. (2020) for SAC: SAC-SA, and TIRL + SA.

The actor loss gains kappa * KL(pi(.|T(s)) || pi(.|T(s~))) on the pre-squash Gaussians (the KL
the Action Diff attack maximizes), with s~ the PGD maximizer of that KL in the eps-ball around s
(`tirl.attacks.pgd.pgd_maximize`: random start, sign steps of eps/steps). As in SA-DDPG and SA-PPO
the regularizer's gradient reaches the actor through both branches, pi(.|T(s~)) at the fixed s~
and the clean pi(.|T(s)). The perturbation is applied before T and PGD differentiates through T by
straight-through (white-box training). The radius grows linearly from 0 at the end of warm-up to
eps over `ramp` steps. SA-DDPG's defaults ramp over a quarter of training (our default) starting
at half of it, with 5 SGLD steps; its default regularizer is the squared action change, where SA-PPO
and this module use the KL.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import torch

from tirl.agent.networks import Actor
from tirl.attacks.base import check_budget
from tirl.attacks.pgd import PGDConfig, gaussian_kl, pgd_maximize
from tirl.errors import UsageError
from tirl.transforms import Transform

Regularizer = Callable[[torch.Tensor], torch.Tensor]  # (E, B, D) states -> (E,) each member's loss


def perturbed_states(actor: Actor, transform: Transform, s: torch.Tensor, eps: float, steps: int) -> torch.Tensor:
    """s~ = argmax over the eps-ball of KL(pi(.|T(s)) || pi(.|T(s~))), per state; s is (E, B, D)."""
    shape = s.shape
    with torch.no_grad():
        mean, log_std = actor(transform(s))

    def kl(x: torch.Tensor) -> torch.Tensor:
        return gaussian_kl(mean, log_std, *actor(transform(x.reshape(shape)))).reshape(-1)

    flat = s.detach().reshape(-1, shape[-1])
    s_adv = pgd_maximize(kl, flat, eps, PGDConfig(steps=steps))
    check_budget(flat, s_adv, eps)
    return s_adv.reshape(shape)


def sa_loss(actor: Actor, transform: Transform, s: torch.Tensor, s_adv: torch.Tensor) -> torch.Tensor:
    """KL(pi(.|T(s)) || pi(.|T(s~))), each member's batch mean (E,); gradient in both branches."""
    return gaussian_kl(*actor(transform(s)), *actor(transform(s_adv.detach()))).mean(-1)


@dataclass(frozen=True)
class SARegularizer:
    """kappa * KL at the PGD state s~, with the eps-ball radius ramped linearly after warm-up."""

    kappa: float
    eps: float
    start: int  # the ramp starts here (end of warm-up)
    ramp: int  # steps from radius 0 to eps (0: eps at once)
    steps: int = 5  # PGD iterations per update

    def eps_at(self, step: int) -> float:
        """The radius at a training step: 0 before start, eps after start + ramp, linear between."""
        if step < self.start:
            return 0.0
        if self.ramp <= 0:
            return self.eps
        return self.eps * min((step - self.start) / self.ramp, 1.0)

    def loss(self, actor: Actor, transform: Transform, s: torch.Tensor, eps: float) -> torch.Tensor:
        """kappa * KL at radius eps; exactly zero (and no PGD) when eps or kappa is 0."""
        if eps == 0 or self.kappa == 0:
            return s.new_zeros(s.shape[0])
        return self.kappa * sa_loss(actor, transform, s, perturbed_states(actor, transform, s, eps, self.steps))

    def at(self, actor: Actor, transform: Transform, step: int) -> Regularizer:
        """The actor regularizer for one update at this training step."""
        eps = self.eps_at(step)
        return lambda s: self.loss(actor, transform, s, eps)


def validate_settings(kappa: float, eps: float | None, steps: int, ramp: int | None) -> None:
    """Reject bad SA settings (NaN included) with one clear line."""
    if not 0 <= kappa < math.inf:
        raise UsageError(f"--sa-reg (kappa) must be a finite number >= 0, got {kappa}")
    if eps is not None and not 0 <= eps < math.inf:
        raise UsageError(f"--sa-eps must be a finite number >= 0, got {eps}")
    if steps < 1:
        raise UsageError(f"--sa-steps must be >= 1, got {steps}")
    if ramp is not None and ramp < 0:
        raise UsageError(f"--sa-ramp must be >= 0, got {ramp}")
