"""The strong PGD setting for the columns beyond the paper: 50 steps, 2 restarts, keep-best, pre-squash.

The paper's protocol (tirl.attacks.pgd defaults: 10 steps of eps/10, last iterate) stays `min-q`;
`min-q-strong` is the same Min Q objective under STRONG_PGD, a fixed preset so that its column means one
thing, and `worst-of` runs its gradient attacks under it. Steps are 2.5 eps / steps (Madry et al. 2018),
so a run from a random start can cross the ball; keep-best makes the longer step safe.
"""

from __future__ import annotations

from typing import Any

import torch

from tirl.attacks.pgd import MinQ

STRONG_PGD: dict[str, Any] = {"steps": 50, "restarts": 2, "keep_best": True, "pre_squash": True}
STEP_SCALE = 2.5  # step size = STEP_SCALE * eps / steps


def strong_step(eps: float, steps: int) -> float | None:
    """The strong setting's PGD step size (None at eps 0, where no step is taken)."""
    return STEP_SCALE * eps / steps if eps > 0 else None


class MinQStrong(MinQ):
    """Min Q under STRONG_PGD (only the seed is an option: the preset is what the column reports)."""

    name = "min-q-strong"

    def __init__(self, eps: float, seed: int | None = None, generator: torch.Generator | None = None):
        super().__init__(eps, seed=seed, generator=generator, step_size=strong_step(eps, STRONG_PGD["steps"]),
                         **STRONG_PGD)
