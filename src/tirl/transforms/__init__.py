"""Input transformations T applied to the policy's input (paper, Section "Various Input Transformations")."""

from __future__ import annotations

from tirl.errors import UsageError
from tirl.transforms.base import Identity, Transform
from tirl.transforms.bdr import BDR
from tirl.transforms.vq import VQ

DEFENSES = ("none", "bdr", "vq")


def make_transform(defense: str, obs_dim: int, *, bin_width: float, codebook_size: int,
                   bdr_mode: str = "round", vq_mode: str = "kmeans") -> Transform:
    """The training-time transformation for a defense name."""
    if defense == "none":
        return Identity()
    if defense == "bdr":
        return BDR(bin_width, mode=bdr_mode)
    if defense == "vq":
        return VQ(codebook_size, obs_dim, mode=vq_mode)
    raise UsageError(f"unknown defense {defense!r}; valid: {', '.join(DEFENSES)}")


__all__ = ["BDR", "DEFENSES", "Identity", "Transform", "VQ", "make_transform"]
