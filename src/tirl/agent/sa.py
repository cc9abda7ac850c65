"""The state-adversarial (SA) regularizer of Zhang et al. (2020) for SAC: SAC-SA, and TIRL + SA.

The actor loss gains kappa * KL(pi(.|T(s)) || pi(.|T(s~))) on the pre-squash Gaussians (the KL
the Action Diff attack maximizes), with s~ the PGD maximizer of that KL in the eps-ball around s
(`tirl.attacks.pgd.pgd_maximize`: random start, sign steps of eps/steps). As in SA-DDPG and SA-PPO
the regularizer's gradient reaches the actor through both branches, pi(.|T(s~)) at the fixed s~
and the clean pi(.|T(s)). The perturbation is applied before T and PGD differentiates through T by
straight-through (white-box training). The radius grows linearly from 0 at the end of warm-up to
eps over `ramp` steps. SA-DDPG's defaults ramp over a quarter of training (our default) starting
at half of it, with 5 SGLD steps; its default regularizer is the squared action change, where SA-PPO
and this module use the KL. In a batched ensemble (tirl.seeds) each member has its own kappa,
radius and ramp, or no regularizer.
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
from tirl.transforms.members import MemberTransforms

Regularizer = Callable[[torch.Tensor], torch.Tensor]  # (E, B, D) states -> (E,) each member's loss
Policy = Callable[[torch.Tensor], tuple[torch.Tensor, torch.Tensor]]  # (E, B, D) states -> pi(.|T(s)): mean, log-std


def perturbed_states(policy: Policy, s: torch.Tensor, eps: list[float], steps: int) -> torch.Tensor:
    """s~ = argmax over the eps-ball of KL(pi(.|T(s)) || pi(.|T(s~))), per state; s is (E, B, D), member i's
    ball of radius eps[i]."""
    shape = s.shape
    with torch.no_grad():
        mean, log_std = policy(s)

    def kl(x: torch.Tensor) -> torch.Tensor:
        return gaussian_kl(mean, log_std, *policy(x.reshape(shape))).reshape(-1)

    flat = s.detach().reshape(-1, shape[-1])
    radius = eps[0] if len(set(eps)) == 1 else torch.tensor(eps, device=s.device).repeat_interleave(shape[1])[:, None]
    s_adv = pgd_maximize(kl, flat, radius, PGDConfig(steps=steps)).reshape(shape)
    for x, x_adv, e in zip(s.detach(), s_adv, eps):
        check_budget(x, x_adv, e)
    return s_adv


def sa_loss(policy: Policy, s: torch.Tensor, s_adv: torch.Tensor) -> torch.Tensor:
    """KL(pi(.|T(s)) || pi(.|T(s~))), each member's batch mean (E,); gradient in both branches."""
    return gaussian_kl(*policy(s), *policy(s_adv.detach())).mean(-1)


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


def actor_regularizer(members: list[SARegularizer | None], actor: Actor, transform: Transform | MemberTransforms,
                      step: int) -> Regularizer | None:
    """The actor regularizer of one update at this training step for E ensemble members, member i with its
    own kappa and radius (None: no SA); None when no member has one. PGD (the members' shared number of
    steps) runs on the members whose term is on at this step only; the others' loss is exactly zero (no
    PGD at all when none is on)."""
    if all(r is None for r in members):
        return None
    on = [i for i, r in enumerate(members) if r is not None and r.kappa > 0 and r.eps_at(step) > 0]
    if not on:
        return lambda s: s.new_zeros(s.shape[0])
    eps, kappa = [members[i].eps_at(step) for i in on], [members[i].kappa for i in on]
    device = next(actor.parameters()).device
    weight = kappa[0] if len(set(kappa)) == 1 else torch.tensor(kappa, device=device)
    if len(on) == len(members):
        policy: Policy = lambda x: actor(transform(x))  # noqa: E731
        return lambda s: weight * sa_loss(policy, s, perturbed_states(policy, s, eps, members[on[0]].steps))
    index, part = torch.tensor(on, device=device), transform.subset(on)
    policy = lambda x: actor(part(x), members=index)  # noqa: E731

    def regularizer(s: torch.Tensor) -> torch.Tensor:
        x = s[index]
        terms = weight * sa_loss(policy, x, perturbed_states(policy, x, eps, members[on[0]].steps))
        return s.new_zeros(s.shape[0]).index_add(0, index, terms)

    return regularizer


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
