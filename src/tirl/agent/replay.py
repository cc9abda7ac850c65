"""FIFO replay buffer of raw observations (standardized on sampling), saved with checkpoints.

The stored states also feed denoiser training after the agent is trained.
"""

from __future__ import annotations

from pathlib import Path
from typing import BinaryIO

import numpy as np

FIELDS = ("obs", "act", "rew", "next_obs", "terminated")


class ReplayBuffer:
    """Fixed-capacity ring buffer; `sample` draws uniformly with replacement.

    Arrays are allocated with np.zeros, whose pages the OS maps only when written, so a 1e6 capacity
    costs memory only as the buffer fills.
    """

    def __init__(self, capacity: int, obs_dim: int, act_dim: int):
        self.capacity, self.size, self.pos = int(capacity), 0, 0
        self.obs = np.zeros((self.capacity, obs_dim), dtype=np.float32)
        self.act = np.zeros((self.capacity, act_dim), dtype=np.float32)
        self.rew = np.zeros(self.capacity, dtype=np.float32)
        self.next_obs = np.zeros((self.capacity, obs_dim), dtype=np.float32)
        self.terminated = np.zeros(self.capacity, dtype=np.float32)

    def add(self, obs: np.ndarray, act: np.ndarray, rew: float, next_obs: np.ndarray, terminated: bool) -> None:
        i = self.pos
        self.obs[i], self.act[i], self.rew[i], self.next_obs[i], self.terminated[i] = obs, act, rew, next_obs, terminated
        self.pos = (self.pos + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def sample(self, batch_size: int, rng: np.random.Generator) -> tuple[np.ndarray, ...]:
        idx = rng.integers(0, self.size, size=batch_size)
        return tuple(getattr(self, f)[idx] for f in FIELDS)

    def states(self) -> np.ndarray:
        """All stored (raw) observations, oldest first."""
        if self.size < self.capacity:
            return self.obs[: self.size]
        return np.concatenate([self.obs[self.pos:], self.obs[: self.pos]])

    def save(self, file: Path | BinaryIO) -> None:
        """Write the filled part (uncompressed npz: fast; not for committing)."""
        n = self.size
        np.savez(file, pos=self.pos, capacity=self.capacity,
                 **{f: getattr(self, f)[:n] for f in FIELDS})

    @classmethod
    def load(cls, path: Path) -> "ReplayBuffer":
        with np.load(path, allow_pickle=False) as data:
            buf = cls(int(data["capacity"]), data["obs"].shape[1], data["act"].shape[1])
            n = data["obs"].shape[0]
            for f in FIELDS:
                getattr(buf, f)[:n] = data[f]
            buf.size, buf.pos = n, int(data["pos"])
        return buf
