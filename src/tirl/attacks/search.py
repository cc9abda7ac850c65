"""Search attacks: score candidate states on the real pipeline and keep each row's most harmful one.

The adaptive attacks (codeword, bin-flip, random-search) need no gradient: every candidate s~ is
scored through `Victim.act`, i.e. through the agent's own T, whatever the threat model, so they
are white-box by nature and gradient masking by T cannot fool them. Objectives (lower is more
harmful): "min-q" = min(Q_1, Q_2)(s, tanh(mu(T(s~)))) at the clean s, as Min Q; "action" =
-||a(s~) - a(s)||_2, the action change. s itself is always a candidate, with its real score, so a
search never returns a state that is better for the agent than s.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from tirl.attacks.base import Attack, Victim
from tirl.errors import UsageError
from tirl.transforms import Transform

OBJECTIVES = ("min-q", "action")


class SearchAttack(Attack):
    """Base of the gradient-free attacks: an objective and batched scoring of candidates."""

    threats = ("white",)  # every candidate is scored through the agent's real T: no gray-box form

    def __init__(self, eps: float, objective: str = "min-q"):
        super().__init__(eps)
        if objective not in OBJECTIVES:
            raise UsageError(f"unknown {self.name} objective {objective!r}; valid: {', '.join(OBJECTIVES)}")
        self.objective = objective

    @torch.no_grad()
    def score(self, victim: Victim, s: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        """Harm of candidate states x (B, M, D) for clean states s (B, D): (B, M), lower is more harmful."""
        batch, m, dim = x.shape
        return self.harm(victim, s, victim.act(x.reshape(-1, dim)).reshape(batch, m, -1))

    @torch.no_grad()
    def harm(self, victim: Victim, s: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        """Harm of actions a (B, M, A) taken in the clean states s (B, D): (B, M)."""
        batch, m, act_dim = a.shape
        a = a.reshape(-1, act_dim)
        if self.objective == "min-q":
            return victim.q(s.repeat_interleave(m, 0), a).min(0).values.reshape(batch, m)
        return -(a - victim.act(s).repeat_interleave(m, 0)).norm(dim=1).reshape(batch, m)

    @torch.no_grad()
    def clean_score(self, victim: Victim, s: torch.Tensor) -> torch.Tensor:
        """Harm of s itself (B,): what no attack may end above."""
        return self.score(victim, s, s[:, None])[:, 0]

    @torch.no_grad()
    def pick(self, victim: Victim, s: torch.Tensor, x: torch.Tensor, allowed: torch.Tensor) -> torch.Tensor:
        """Each row's most harmful of s itself and its allowed candidates x (B, M, D): (B, D).

        s is a candidate with its real score and wins ties, so the attack never does better for the
        agent than no attack."""
        chosen, rows = s.clone(), allowed.any(1)
        if rows.any():
            pool, kept = torch.cat([s[rows, None], x[rows]], 1), F.pad(allowed[rows], (1, 0), value=True)
            scores = self.score(victim, s[rows], pool)
            scores = torch.where(kept & ~scores.isnan(), scores, torch.inf)  # a NaN judge never picks
            chosen[rows] = pool[torch.arange(pool.shape[0], device=s.device), scores.argmin(1)]
        return chosen


def require(victim: Victim, kind: type[Transform], attack: str) -> Transform:
    """The victim's T if it is of the kind the attack searches, else a usage error."""
    if not isinstance(victim.transform, kind):
        raise UsageError(f"the {attack} attack needs an agent with T = {kind.name}, "
                         f"this one has T = {victim.transform.name}")
    return victim.transform
