"""Per-environment values from the paper (Table 1 and the experimental setup).

eps values are in per-dimension std units of the run's frozen observation normalizer.
"""

from __future__ import annotations

from dataclasses import dataclass

from tirl.errors import UsageError


@dataclass(frozen=True)
class Preset:
    """The paper's settings for one environment."""

    env_id: str
    train_steps: int
    attack_eps: float
    bin_width: float
    codebook_size: int
    denoiser_eps: float
    warmup_steps: int = 5_000
    in_paper: bool = True


PRESETS: dict[str, Preset] = {
    p.env_id: p
    for p in (
        Preset("Ant-v5", 3_000_000, 0.15, 0.05, 500_000, 0.15),
        Preset("Hopper-v5", 1_000_000, 0.075, 0.15, 500_000, 0.1),
        Preset("Walker2d-v5", 3_000_000, 0.05, 0.1, 100_000, 0.05),
        Preset("InvertedPendulum-v5", 200_000, 0.3, 0.05, 300_000, 0.3, warmup_steps=1_000),
        Preset("Reacher-v5", 200_000, 1.0, 0.4, 200_000, 0.25, warmup_steps=1_000),
        # Not in the paper; values follow Walker2d (same observation size, the literature's usual eps).
        Preset("HalfCheetah-v5", 3_000_000, 0.15, 0.1, 100_000, 0.15, in_paper=False),
    )
}


def preset(env_id: str) -> Preset:
    """The preset for env_id, or a UsageError listing the valid environments."""
    try:
        return PRESETS[env_id]
    except KeyError:
        raise UsageError(f"unknown environment {env_id!r}; valid: {', '.join(PRESETS)}") from None
