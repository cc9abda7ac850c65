"""Vector quantization: each state replaced by its nearest codeword (paper Eq. vq_learning).

The codebook C (K x D, D = the full state dimension) is learned online, concurrently with the agent:
- `kmeans` (default): initialised from observed states, then mini-batch k-means steps (Sculley
  2010) on every batch of standardized states, with per-codeword learning rates 1/count (count
  capped so the codebook keeps tracking the changing state distribution), and dead-codeword
  restarts onto the batch states it quantizes worst.
- `official`: the authors' variant: N(0, 1) init and Adam steps on MSE(c_idx(s), s) (`loss`).
The nearest-neighbour search is exact: brute force chunked over K for small codebooks, and for large
k-means codebooks (K >= index_min) a Voronoi-cell index (`vq_index.CodebookIndex`) that the k-means
steps keep in step row by row; any other change to the codebook (initialize, load_state_dict, an
in-place edit) is noticed through the tensor's version counter and rebuilds the index lazily, as
does a doubling of distinct codewords (the cells are sized for them). A codebook on a CUDA device
(`--device cuda`) is searched by brute force there: the index is a CPU structure.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from tirl.errors import UsageError
from tirl.transforms.base import Transform, straight_through
from tirl.transforms.vq_index import CodebookIndex, brute_force_nearest

VQ_MODES = ("kmeans", "official")


class VQ(Transform):
    """Nearest-codeword quantizer with a straight-through gradient."""

    name = "vq"

    def __init__(self, codebook_size: int, dim: int, mode: str = "kmeans", *, count_cap: float = 1000.0,
                 restart_every: int = 200, chunk_elems: int = 1 << 22, index_min: int = 50_000, seed: int = 0):
        super().__init__()
        if codebook_size < 1:
            raise UsageError(f"VQ codebook size K must be >= 1, got {codebook_size}")
        if mode not in VQ_MODES:
            raise UsageError(f"unknown VQ mode {mode!r}; valid: {', '.join(VQ_MODES)}")
        self.K, self.dim, self.mode = int(codebook_size), int(dim), mode
        self.count_cap, self.restart_every, self.chunk_elems = count_cap, restart_every, chunk_elems
        self.index_min = index_min
        self._index: CodebookIndex | None = None
        self._index_version = -1  # codebook._version the index reflects
        self._memo: tuple[torch.Tensor, int, torch.Tensor] | None = None  # last (x, codebook version, idx)
        self._usage_sums = (0.0, 0, 0.0)  # sum(u log u), used codewords, sum(u): O(batch) usage statistics
        self._usage_version = -1  # usage._version the sums reflect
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
        """Exact index of the nearest codeword for each row of x (N x D).

        A repeated query on an unchanged codebook (the actor's batch, then `learn` on it) is answered
        from the last result.
        """
        x = x.detach().reshape(-1, self.dim)
        memo = self._memo
        if (memo is not None and memo[1] == self.codebook._version and memo[0].shape == x.shape
                and torch.equal(memo[0], x)):
            return memo[2]
        if self.mode == "kmeans" and self.K >= self.index_min and x.device.type == "cpu":
            idx = self._synced_index().search(x)
        else:
            idx = brute_force_nearest(x, self.codebook.detach(), self.chunk_elems)
        self._memo = (x.clone(), self.codebook._version, idx)
        return idx

    def _synced_index(self) -> CodebookIndex:
        """The search index, rebuilt if the codebook changed other than through `_write_rows`, or when
        duplicates drifting apart have outgrown its cells."""
        if self._index is None or self._index_version != self.codebook._version or self._index.outgrown():
            self._index = CodebookIndex(self.codebook.detach())
            self._index_version = self.codebook._version
        return self._index

    def _write_rows(self, ids: torch.Tensor, rows: torch.Tensor) -> None:
        """codebook[ids] = rows (ids distinct), re-filing those rows in the index if it was in step."""
        in_step = self._index is not None and self._index_version == self.codebook._version
        moved = (self.codebook[ids] != rows).any(1)  # a codeword on its batch mean already stays put
        self.codebook[ids] = rows
        if in_step:
            self._index.update(ids[moved], rows[moved])  # (re-filing an unmoved copy would unchain it)
            self._index_version = self.codebook._version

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
        self._reset_usage()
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
        codes, inverse, n = torch.unique(idx, return_inverse=True, return_counts=True)
        self._count_usage(codes, n.to(self.usage.dtype))
        self.steps += 1
        if self.mode == "kmeans":
            self._kmeans_step(s, codes, inverse, n.to(s.dtype))
            if int(self.steps) % self.restart_every == 0:
                self._restart_dead(s, err)
        return {"vq/quantization_mse": float(err.mean()), **self.usage_stats()}

    def _kmeans_step(self, s: torch.Tensor, codes: torch.Tensor, inverse: torch.Tensor, n: torch.Tensor) -> None:
        """Move each used codeword codes[j] towards the mean of its n[j] batch states (inverse: each state's j)."""
        means = s.new_zeros(codes.shape[0], self.dim).index_add_(0, inverse, s) / n[:, None]
        counts = torch.clamp(self.counts[codes] + n, max=self.count_cap)
        self.counts[codes] = counts
        rate = (n / counts)[:, None]
        old = self.codebook[codes]
        self._write_rows(codes, old + rate * (means - old))

    def _restart_dead(self, s: torch.Tensor, err: torch.Tensor) -> None:
        """Move codewords unused since the last check onto the worst-quantized batch states."""
        dead = torch.nonzero(self.usage == 0).flatten()
        m = min(dead.shape[0], s.shape[0])
        if m > 0:
            dead = dead[torch.randperm(dead.shape[0], generator=self._gen)[:m]]
            worst = torch.topk(err, m).indices
            self._write_rows(dead, s[worst])
            self.counts[dead] = 1.0
        self._reset_usage()

    def _reset_usage(self) -> None:
        self.usage.zero_()
        self._usage_sums, self._usage_version = (0.0, 0, 0.0), self.usage._version

    def _count_usage(self, codes: torch.Tensor, n: torch.Tensor) -> None:
        """usage[codes] += n, updating the sums behind `usage_stats` for the touched codewords only."""
        old = self.usage[codes]
        in_step = self._usage_version == self.usage._version
        self.usage.index_add_(0, codes, n)
        if in_step:
            new = old + n
            ulogu, used, total = self._usage_sums
            self._usage_sums = (ulogu + float((torch.xlogy(new, new) - torch.xlogy(old, old)).sum()),
                                used + int((old == 0).sum()), total + float(n.sum()))
            self._usage_version = self.usage._version

    def usage_stats(self) -> dict[str, float]:
        """Perplexity and active fraction of codeword usage since the last restart check.

        From running sums (O(batch) per step, not O(K)); recomputed over K if usage changed otherwise.
        """
        if self._usage_version != self.usage._version:
            u = self.usage.double()
            self._usage_sums = (float(torch.xlogy(u, u).sum()), int((u > 0).sum()), float(u.sum()))
            self._usage_version = self.usage._version
        ulogu, used, total = self._usage_sums
        if total <= 0:
            return {"vq/perplexity": 0.0, "vq/active_fraction": 0.0}
        entropy = math.log(total) - ulogu / total  # -sum p log p with p = u / total
        return {"vq/perplexity": math.exp(entropy), "vq/active_fraction": used / self.K}

    def extra_repr(self) -> str:
        return f"K={self.K}, dim={self.dim}, mode={self.mode}"
