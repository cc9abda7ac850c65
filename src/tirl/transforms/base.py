"""The transformation interface: T(s) on standardized states, differentiable for white-box attacks."""

from __future__ import annotations

import torch
from torch import nn


class Transform(nn.Module):
    """T: standardized state -> policy input. `forward` carries the white-box gradient."""

    name = "base"

    def forward(self, s: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def learn(self, s: torch.Tensor) -> dict[str, float]:
        """One online learning step on a batch of standardized states (no-op when T has no state)."""
        return {}

    def loss(self, s: torch.Tensor) -> torch.Tensor | None:
        """A loss to add to the agent's when T is trained by gradient (official VQ), else None."""
        return None

    def initialize(self, s: torch.Tensor) -> None:
        """Set up data-dependent state from the states seen so far (no-op by default)."""

    def equivalent(self, other: "Transform") -> bool:
        """Whether other computes the same T and neither holds state (then ensemble members share one call)."""
        return other is self


class Identity(Transform):
    """T(s) = s: the undefended agent."""

    name = "none"

    def forward(self, s: torch.Tensor) -> torch.Tensor:
        return s

    def equivalent(self, other: Transform) -> bool:
        return type(other) is Identity


def straight_through(s: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
    """Value exactly q, gradient of the identity w.r.t. s (Bengio et al. 2013; BPDA in the white-box attacks).

    s - s.detach() is exactly 0, so the value is bit-for-bit the codeword or bin centre."""
    return q.detach() + (s - s.detach())
