"""Bin-flip attack on BDR: a beam search over the bins each coordinate can reach inside the eps-box.

Coordinate k reaches the bins its interval [s_k - eps, s_k + eps] touches; moving it to bin b
puts it at the midpoint of bin b intersected with that interval, strictly inside both, so every
candidate is a real point of the box whose T is scored on the real pipeline. Each round extends
every beam member by one coordinate moved to another reachable bin; the beam keeps the `beam` most
harmful distinct bin patterns seen so far. The output is the beam's best pattern if it is more
harmful than s itself, else s: when every reachable flip helps the agent, nothing is flipped.
"""

from __future__ import annotations

import torch

from tirl.attacks.base import Victim
from tirl.attacks.search import SearchAttack, require
from tirl.errors import UsageError
from tirl.transforms import BDR


class BinFlip(SearchAttack):
    """Greedy (beam=1) or beam search over per-coordinate bins, minimizing Q (or maximizing the action change)."""

    name = "bin-flip"
    needs = BDR.name

    def __init__(self, eps: float, objective: str = "min-q", beam: int = 4, rounds: int | None = None):
        super().__init__(eps, objective)
        if beam < 1:
            raise UsageError(f"bin-flip beam must be >= 1, got {beam}")
        if rounds is not None and rounds < 1:
            raise UsageError(f"bin-flip rounds must be >= 1, got {rounds}")
        self.beam, self.rounds = int(beam), rounds

    def prepare(self, victim: Victim, context) -> None:
        require(victim, BDR, self.name)

    def perturb(self, victim: Victim, s: torch.Tensor) -> torch.Tensor:
        bdr = require(victim, BDR, self.name)
        moves, movable = bin_moves(bdr, s, self.eps)  # (B, D, N) coordinate values, valid where movable
        batch, dim, n = moves.shape
        if not movable.any():
            return s.clone()
        beam, beam_scores = s[:, None], torch.full((batch, 1), torch.inf, dtype=s.dtype, device=s.device)
        for _ in range(self.rounds or dim):
            members = beam.shape[1]
            grown = beam[:, :, None, None].expand(batch, members, dim, n, dim).clone()
            coord = torch.arange(dim, device=s.device)
            grown[:, :, coord, :, coord] = moves.permute(1, 0, 2)[:, :, None].expand(dim, batch, members, n)
            grown = grown.reshape(batch, -1, dim)
            new = movable[:, None].expand(batch, members, dim, n).reshape(batch, -1)
            new &= (bdr.quantize(grown) != bdr.quantize(beam).repeat_interleave(dim * n, 1)).any(-1)
            scores = torch.full(new.shape, torch.inf, dtype=s.dtype, device=s.device)
            rows = new.any(1)
            if not rows.any():
                break
            scores[rows] = torch.where(new[rows], self.score(victim, s[rows], grown[rows]), torch.inf)
            beam, beam_scores = self.keep(bdr, torch.cat([beam, grown], 1), torch.cat([beam_scores, scores], 1))
        better = beam_scores[:, 0] < self.clean_score(victim, s)
        return torch.where(better[:, None], beam[:, 0], s)

    def keep(self, bdr: BDR, pool: torch.Tensor, scores: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The `beam` lowest-scoring candidates per row with distinct bin patterns, best first."""
        keys, rows = bdr.quantize(pool), torch.arange(pool.shape[0], device=pool.device)
        scores, kept, kept_scores = scores.clone(), [], []
        for _ in range(min(self.beam, pool.shape[1])):
            best = scores.argmin(1)
            kept.append(pool[rows, best])
            kept_scores.append(scores[rows, best])
            scores = torch.where((keys == keys[rows, best][:, None]).all(-1), torch.inf, scores)
        return torch.stack(kept, 1), torch.stack(kept_scores, 1)


def bin_moves(bdr: BDR, s: torch.Tensor, eps: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Per coordinate, a point strictly inside each other bin its interval reaches (B, D, N; s_k where masked out)."""
    w = bdr.bin_width
    op = torch.round if bdr.mode == "round" else torch.floor
    first, last, own = op((s - eps) / w), op((s + eps) / w), op(s / w)
    n = int((last - first).max()) + 1
    bins = first[..., None] + torch.arange(n, dtype=s.dtype, device=s.device)
    lower_edge = (bins - 0.5) * w if bdr.mode == "round" else bins * w
    low = torch.maximum(lower_edge, (s - eps)[..., None])
    high = torch.minimum(lower_edge + w, (s + eps)[..., None])
    movable = (bins <= last[..., None]) & (bins != own[..., None]) & (low < high)
    return torch.where(movable, (low + high) / 2, s[..., None]), movable
