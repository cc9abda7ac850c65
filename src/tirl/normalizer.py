"""Running mean/std observation standardization.

Transforms and attacks work in this standardized space, so eps is measured in per-dimension std
units. Statistics update while training until `freeze()` (by default at the end of warm-up, so BDR
bins and the VQ codebook sit in a fixed frame); they are always frozen at evaluation.
"""

from __future__ import annotations

import numpy as np
import torch

STD_FLOOR = 0.1  # the official code floors the variance at 1e-2


class Normalizer:
    """Chan/Welford running moments over every observation seen, with a std floor."""

    def __init__(self, dim: int, std_floor: float = STD_FLOOR):
        self.dim = dim
        self.std_floor = std_floor
        self.count = 0
        self.mean = np.zeros(dim, dtype=np.float64)
        self.m2 = np.zeros(dim, dtype=np.float64)
        self.frozen = False

    def update(self, obs: np.ndarray) -> None:
        """Fold a batch (or one) observation into the running moments, unless frozen."""
        if self.frozen:
            return
        x = np.asarray(obs, dtype=np.float64).reshape(-1, self.dim)
        n = x.shape[0]
        batch_mean = x.mean(axis=0)
        delta = batch_mean - self.mean
        total = self.count + n
        self.mean = self.mean + delta * n / total
        self.m2 = self.m2 + ((x - batch_mean) ** 2).sum(axis=0) + delta**2 * self.count * n / total
        self.count = total

    def freeze(self) -> None:
        """Stop updating: from now on the standardized frame is fixed."""
        self.frozen = True

    @property
    def std(self) -> np.ndarray:
        var = self.m2 / max(self.count, 1) if self.count > 0 else np.ones(self.dim)
        return np.maximum(np.sqrt(var), self.std_floor)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """Standardize raw observations (float32)."""
        return ((obs - self.mean) / self.std).astype(np.float32)

    def unnormalize(self, z: np.ndarray) -> np.ndarray:
        """Map standardized observations back to raw units."""
        return (z * self.std + self.mean).astype(np.float32)

    def state_dict(self) -> dict[str, torch.Tensor]:
        return {
            "count": torch.tensor([self.count], dtype=torch.float64),
            "mean": torch.from_numpy(self.mean.copy()),
            "m2": torch.from_numpy(self.m2.copy()),
            "frozen": torch.tensor([float(self.frozen)], dtype=torch.float64),
            "std_floor": torch.tensor([self.std_floor], dtype=torch.float64),
        }

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        self.count = int(state["count"].item())
        self.mean = state["mean"].numpy().astype(np.float64).copy()
        self.m2 = state["m2"].numpy().astype(np.float64).copy()
        self.frozen = bool(state["frozen"].item())
        self.std_floor = float(state["std_floor"].item())
        self.dim = self.mean.shape[0]
