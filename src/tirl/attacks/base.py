"""The state adversary's common interface (paper Section "Test-time Adversarial Attacks").

An attack maps a batch of standardized states s (B, D) to s~ with ||s~ - s||_inf <= eps. The
budget is checked on every call: a violation is a bug in tirl and raises, it is never clipped.
What the attacker may differentiate through is fixed by the threat model of its Victim:
- gray: the policy network and critics, not T (T is bypassed in gradients; the agent still applies
  T when it acts);
- white: T too (straight-through for BDR/VQ, i.e. BPDA; real autograd for denoisers).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import torch

from tirl.agent.networks import Actor, TwinCritic
from tirl.envs import make_env
from tirl.errors import UsageError
from tirl.normalizer import Normalizer
from tirl.transforms import Transform

THREATS = ("gray", "white")
BUDGET_TOL = 1e-5  # float32 rounding of s + delta


class BudgetViolation(AssertionError):
    """An attack produced a state outside the eps-ball (a bug, never silently clipped)."""


def check_budget(s: torch.Tensor, s_adv: torch.Tensor, eps: float) -> None:
    """Raise BudgetViolation unless ||s_adv - s||_inf <= eps for every row (and s_adv is finite)."""
    if s_adv.shape != s.shape:
        raise BudgetViolation(f"attack changed the state shape {tuple(s.shape)} -> {tuple(s_adv.shape)}")
    if not torch.isfinite(s_adv).all():
        raise BudgetViolation("attack produced a non-finite state")
    worst = float((s_adv - s).abs().max()) if s.numel() else 0.0
    if worst > eps + BUDGET_TOL:
        raise BudgetViolation(f"attack left the eps-ball: ||s~ - s||_inf = {worst:.6g} > eps = {eps:.6g}")


def project(s: torch.Tensor, s_adv: torch.Tensor, eps: float) -> torch.Tensor:
    """Project s_adv onto the l_inf ball of radius eps around s (the PGD projection step)."""
    return s + (s_adv - s).clamp(-eps, eps)


@dataclass
class Victim:
    """What the attacker knows: the agent's networks, the test-time transformation, the threat model."""

    actor: Actor
    critic: TwinCritic
    transform: Transform
    threat: str = "white"

    def __post_init__(self) -> None:
        if self.threat not in THREATS:
            raise UsageError(f"unknown threat model {self.threat!r}; valid: {', '.join(THREATS)}")

    @property
    def device(self) -> torch.device:
        """Where the agent's networks live (tirl.device): the attack's states live there too."""
        return next(self.actor.parameters()).device

    def attacked_input(self, s: torch.Tensor) -> torch.Tensor:
        """The policy input as the attacker models it: T(s) in white-box, s in gray-box."""
        return self.transform(s) if self.threat == "white" else s

    def mean(self, s: torch.Tensor) -> torch.Tensor:
        """Pre-squash Gaussian mean and log-std the attacker's gradient flows through; s is (B, D)."""
        mean, log_std = self.actor(self.attacked_input(s).unsqueeze(0))
        return mean[0], log_std[0]

    @torch.no_grad()
    def act(self, s: torch.Tensor) -> torch.Tensor:
        """The action the agent really takes on s: tanh(mu(T(s))), whatever the threat model."""
        return self.actor.deterministic(self.transform(s).unsqueeze(0))[0]

    def q(self, s: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        """Both critics Q_1, Q_2 at (s, a): (2, B)."""
        return self.critic(s.unsqueeze(0), a.unsqueeze(0))[0]


@dataclass
class AttackContext:
    """What a learned attack (Robust Sarsa critics, PA-AD director) needs to train and cache itself."""

    env_id: str
    normalizer: Normalizer  # frozen statistics of the victim run
    cache_dir: Path | None  # <run>/attackers/: trained once per victim, reused afterwards
    seed: int = 0
    budget: float = 1.0  # multiplies the attacker's default training budget (steps)
    action_range: str = "env"  # the victim run's (tirl.envs.make_env)

    def make_env(self) -> gym.Env:
        """An environment the victim acts in as it was trained to."""
        return make_env(self.env_id, action_range=self.action_range)


class Attack:
    """Base class: subclasses implement `perturb`; calling the attack checks the budget."""

    name = "attack"
    needs: str | None = None  # the T an adaptive attack searches ("bdr", "vq"); None: it attacks any agent
    # The threat models the attack has a form for. A gray-box attacker does not know T, so an attack that
    # always scores its candidates through the agent's real T (the adaptive searches) is white-box only,
    # and its cells must never be created or reported as gray-box ones.
    threats: tuple[str, ...] = ("gray", "white")

    @classmethod
    def applies_to(cls, transform: str) -> bool:
        """Whether the attack can run against an agent whose T is named `transform` ("none" for plain SAC)."""
        return cls.needs is None or cls.needs == transform

    def __init__(self, eps: float):
        if not eps >= 0:  # also rejects NaN
            raise UsageError(f"eps must be >= 0, got {eps}")
        self.eps = float(eps)

    def perturb(self, victim: Victim, s: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def __call__(self, victim: Victim, s: torch.Tensor) -> torch.Tensor:
        if self.eps == 0:
            return s.clone()
        s_adv = self.perturb(victim, s.detach()).detach()
        check_budget(s, s_adv, self.eps)
        return s_adv

    def prepare(self, victim: Victim, context: AttackContext) -> None:
        """Train or load what the attack learns about this victim (no-op for optimisation attacks)."""

    def cache_files(self, victim: Victim, context: AttackContext) -> list[Path]:
        """The files in context's cache that prepare loads for this victim (a learned attack's trained parts),
        whether or not they exist yet: what an export must carry so that nothing is retrained."""
        return []

    def reset(self, n_envs: int) -> None:
        """Called at the start of an evaluation with the number of parallel episodes (stateful attacks)."""

