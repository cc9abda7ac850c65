"""Input transformations T applied to the policy's input (paper, Section "Various Input Transformations")."""

from __future__ import annotations

import math

from tirl.errors import UsageError
from tirl.transforms.base import Identity, Transform
from tirl.transforms.bdr import BDR, BDR_MODES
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


SPEC_SYNTAX = f"identity or bdr:<bin width>[:{'|'.join(BDR_MODES)}]"


def is_spec(spec: str) -> bool:
    """Whether a test-time defense names a parameter-free T (rather than a fitted denoiser)."""
    return spec == "identity" or ":" in spec


def from_spec(spec: str) -> Transform:
    """The test-time T a spec names, in place of the agent's own: 'identity', or 'bdr:<bW>[:<mode>]' (e.g.
    bdr:0.1:floor, the official evaluation scripts' T whatever bW the agent trained with)."""
    if spec == "identity":
        return Identity()
    kind, *fields = spec.split(":")
    mode = fields[1] if len(fields) == 2 else "round"
    try:
        width = float(fields[0]) if kind == "bdr" and len(fields) in (1, 2) else math.nan
    except ValueError:
        width = math.nan
    if not 0 < width < math.inf or mode not in BDR_MODES:
        raise UsageError(f"bad test-time transform {spec!r}; valid: {SPEC_SYNTAX}")
    return BDR(width, mode=mode)


def canonical_spec(spec: str) -> str:
    """One spelling per test-time T (bdr:0.10 and bdr:0.1:round are one), for file names and table rows."""
    t = from_spec(spec)
    return f"bdr:{t.bin_width:g}:{t.mode}" if isinstance(t, BDR) else "identity"


__all__ = ["BDR", "DEFENSES", "Identity", "SPEC_SYNTAX", "Transform", "VQ", "canonical_spec", "from_spec",
           "is_spec", "make_transform"]
