"""Vector quantization: each state replaced by its nearest codeword (paper Eq. vq_learning).

The codebook C (K x D, D = the full state dimension) is learned online, concurrently with the agent:
- `kmeans` (default): initialised from observed states, then mini-batch k-means steps (Sculley
  2010) on every batch of standardized states, with per-codeword learning rates 1/count (count
  capped so the codebook keeps tracking the changing state distribution), and dead-codeword
  restarts onto the batch states it quantizes worst.
- `official`: the authors' variant: N(0, 1) init and Adam steps on MSE(c_idx(s), s) (`loss`).
The nearest-neighbour search is exact and chunked over K, so no B x K matrix is ever held at once.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from tirl.errors import UsageError
from tirl.transforms.base import Transform, straight_through

VQ_MODES = ("kmeans", "official")


class VQ(Transform):
    """Nearest-codeword quantizer with a straight-through gradient."""

    name = "vq"

    def __init__(self, codebook_size: int, dim: int, mode: str = "kmeans", *, count_cap: float = 1000.0,
                 restart_every: int = 200, chunk_elems: int = 1 << 22, seed: int = 0):
        super().__init__()
        if codebook_size < 1:
            raise UsageError(f"VQ codebook size K must be >= 1, got {codebook_size}")
        if mode not in VQ_MODES:
            raise UsageError(f"unknown VQ mode {mode!r}; valid: {', '.join(VQ_MODES)}")
        self.K, self.dim, self.mode = int(codebook_size), int(dim), mode
        self.count_cap, self.restart_every, self.chunk_elems = count_cap, restart_every, chunk_elems
        self._gen = torch.Generator().manual_seed(seed)
        if mode == "official":
            self.codebook = nn.Parameter(torch.randn(self.K, dim, generator=self._gen))
        else:
            self.register_buffer("codebook", torch.zeros(self.K, dim))
        self.register_buffer("counts", torch.zeros(self.K))
        self.register_buffer("usage", torch.zeros(self.K))
        self.register_buffer("steps", torch.zeros((), dtype=torch.long))
        self.register_buffer("initialized", torch.tensor(mode == "official"))

    def nearest(self, x: torch.Tensor) -> torch.Tensor:
        """Exact index of the nearest codeword for each row of x (N x D), chunked over K."""
        x = x.detach().reshape(-1, self.dim)
        codebook = self.codebook.detach()
        norms = (codebook * codebook).sum(1)
        chunk = max(1, self.chunk_elems // max(x.shape[0], 1))
        best_d = torch.full((x.shape[0],), math.inf, dtype=x.dtype)
        best_i = torch.zeros(x.shape[0], dtype=torch.long)
        for start in range(0, self.K, chunk):
            # ||x - c||^2 - ||x||^2 = ||c||^2 - 2 x.c ; the row constant ||x||^2 does not change argmin
            d = torch.addmm(norms[start:start + chunk], x, codebook[start:start + chunk].T, alpha=-2.0)
            d_min, i_min = d.min(1)
            better = d_min < best_d
            best_d = torch.where(better, d_min, best_d)
            best_i = torch.where(better, i_min + start, best_i)
        return best_i

    def quantize(self, s: torch.Tensor) -> torch.Tensor:
        """The nearest codeword of each state (no gradient)."""
        return self.codebook.detach()[self.nearest(s)].reshape(s.shape)

    def forward(self, s: torch.Tensor) -> torch.Tensor:
        return straight_through(s, self.quantize(s))

    def initialize(self, s: torch.Tensor) -> None:
        """k-means init: K codewords drawn from observed states (repeats become dead and restart)."""
        if self.mode == "official":
            return
        s = s.detach().reshape(-1, self.dim)
        if s.shape[0] >= self.K:
            pick = torch.randperm(s.shape[0], generator=self._gen)[: self.K]
        else:
            pick = torch.randint(s.shape[0], (self.K,), generator=self._gen)
        self.codebook.copy_(s[pick])
        self.counts.fill_(1.0)
        self.usage.zero_()
        self.initialized.fill_(True)

    def loss(self, s: torch.Tensor) -> torch.Tensor | None:
        """Official variant: MSE(c_idx(s), s), stepped by the agent's Adam; None for k-means."""
        if self.mode != "official":
            return None
        s = s.detach().reshape(-1, self.dim)
        return ((self.codebook[self.nearest(s)] - s) ** 2).mean()

    @torch.no_grad()
    def learn(self, s: torch.Tensor) -> dict[str, float]:
        """One mini-batch k-means step on a batch of standardized states; returns codebook metrics."""
        s = s.detach().reshape(-1, self.dim)
        idx = self.nearest(s)
        err = ((self.codebook[idx] - s) ** 2).sum(1)
        self.usage.index_add_(0, idx, torch.ones_like(err))
        self.steps += 1
        if self.mode == "kmeans":
            self._kmeans_step(s, idx)
            if int(self.steps) % self.restart_every == 0:
                self._restart_dead(s, err)
        return {"vq/quantization_mse": float(err.mean()), **self.usage_stats()}

    def _kmeans_step(self, s: torch.Tensor, idx: torch.Tensor) -> None:
        codes, inverse = torch.unique(idx, return_inverse=True)
        n = torch.bincount(inverse, minlength=codes.shape[0]).to(s.dtype)
        means = torch.zeros(codes.shape[0], self.dim).index_add_(0, inverse, s) / n[:, None]
        counts = torch.clamp(self.counts[codes] + n, max=self.count_cap)
        self.counts[codes] = counts
        rate = (n / counts)[:, None]
        self.codebook[codes] += rate * (means - self.codebook[codes])

    def _restart_dead(self, s: torch.Tensor, err: torch.Tensor) -> None:
        """Move codewords unused since the last check onto the worst-quantized batch states."""
        dead = torch.nonzero(self.usage == 0).flatten()
        m = min(dead.shape[0], s.shape[0])
        if m > 0:
            dead = dead[torch.randperm(dead.shape[0], generator=self._gen)[:m]]
            worst = torch.topk(err, m).indices
            self.codebook[dead] = s[worst]
            self.counts[dead] = 1.0
        self.usage.zero_()

    def usage_stats(self) -> dict[str, float]:
        """Perplexity and active fraction of codeword usage since the last restart check."""
        total = self.usage.sum()
        if total <= 0:
            return {"vq/perplexity": 0.0, "vq/active_fraction": 0.0}
        p = self.usage / total
        entropy = -(p[p > 0] * p[p > 0].log()).sum()
        return {"vq/perplexity": float(entropy.exp()), "vq/active_fraction": float((self.usage > 0).float().mean())}

    def extra_repr(self) -> str:
        return f"K={self.K}, dim={self.dim}, mode={self.mode}"
