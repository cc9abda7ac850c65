"""The transformations of a batched ensemble's members: member i's own T_i on its slice of (E, B, D).

Each member keeps its own transformation object (its VQ codebook and search index, its BDR bin
width), so an ensemble mixes defenses. Runs of members that compute the same stateless T (the seeds
of one BDR config) are applied in one call, as one shared T was before.
"""

from __future__ import annotations

import torch
from torch import nn

from tirl.transforms.base import Transform


class MemberTransforms(nn.Module):
    """T_i applied to slice i of an (E, B, D) batch (each member learns and initialises its own T_i)."""

    def __init__(self, transforms: list[Transform]):
        super().__init__()
        self.members = nn.ModuleList(transforms)
        self.groups = runs_of_equivalent(transforms)

    def forward(self, s: torch.Tensor) -> torch.Tensor:
        if len(self.groups) == 1:
            return self.groups[0][2](s)
        return torch.cat([t(s[lo:hi]) for lo, hi, t in self.groups])

    def subset(self, members: list[int]) -> "MemberTransforms":
        """The transformations of some members (the same objects), for a batch of their slices only."""
        return MemberTransforms([self.members[i] for i in members])

    def loss(self, s: torch.Tensor) -> torch.Tensor | None:
        """The sum of the members' own losses (official VQ), None when no member has one."""
        losses = [loss for t, x in zip(self.members, s) if (loss := t.loss(x)) is not None]
        return sum(losses[1:], losses[0]) if losses else None


def runs_of_equivalent(transforms: list[Transform]) -> list[tuple[int, int, Transform]]:
    """(first, end, T) for each run of consecutive members whose transformations compute the same stateless T."""
    groups: list[tuple[int, int, Transform]] = []
    for i, t in enumerate(transforms):
        if groups and groups[-1][2].equivalent(t):
            groups[-1] = (groups[-1][0], i + 1, groups[-1][2])
        else:
            groups.append((i, i + 1, t))
    return groups
