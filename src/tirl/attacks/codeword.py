"""Codeword attack on VQ: jump to the reachable codeword with the most harmful action.

Codeword c_j can be T(s~) for some s~ in the eps-box only if its flip radius against the clean
codeword c_i (tirl.certify) is below eps. Of the `pool` codewords of smallest flip radius that pass
this test, the `candidates` whose own action pi(c_j) is most harmful get a witness: a point of the
box as deep inside c_j's Voronoi cell as `steps` iterations of projected sign ascent on a soft-min
of its distances to the bisectors find (from c_j projected onto the box). The box corner
s + eps sign(c_j - c_i) of the smallest-radius codeword is one more witness: when the state is not
certified it leaves c_i's cell. A witness counts only if T really moves it off c_i, and it is
scored at the codeword T gives it, so every jump is realized by a point of the box; the output is
the most harmful of s itself and the witnesses, so it never helps the agent.
"""
from __future__ import annotations

import torch

from tirl.attacks.base import Victim
from tirl.attacks.search import SearchAttack, require
from tirl.certify import vq_flip_radii
from tirl.errors import UsageError
from tirl.transforms import VQ

SOFTMIN = 0.02  # soft-min temperature of the cell-depth ascent, in units of eps
FIRST_STEP, DECAY = 0.5, 0.93  # its sign-step sizes: eps * FIRST_STEP * DECAY^step


class CodewordAttack(SearchAttack):
    """Rank reachable codewords by harm, realize the top ones by witnesses, output the most harmful witness."""

    name = "codeword"
    needs = VQ.name

    def __init__(self, eps: float, objective: str = "min-q", candidates: int = 16, pool: int = 1024,
                 steps: int = 30):
        super().__init__(eps, objective)
        if candidates < 1 or pool < 1 or steps < 1:
            raise UsageError(f"codeword candidates, pool and steps must be >= 1, got {candidates}, {pool}, {steps}")
        self.candidates, self.pool, self.steps = int(candidates), max(int(pool), int(candidates)), int(steps)

    def prepare(self, victim: Victim, context) -> None:
        require(victim, VQ, self.name)

    def perturb(self, victim: Victim, s: torch.Tensor) -> torch.Tensor:
        vq = require(victim, VQ, self.name)
        codebook, c_i = vq.codebook.detach(), vq.quantize(s)
        radii, index = vq_flip_radii(vq, s, min(self.pool, vq.K), self.eps)
        width = max(int((radii < self.eps).sum(1).max()), 1)  # radii are sorted: drop columns unused by all rows
        radii, index = radii[:, :width], index[:, :width]
        ranked = torch.where(radii < self.eps, self.codeword_harm(victim, s, codebook[index.clamp_min(0)]), torch.inf)
        top = ranked.topk(min(self.candidates, ranked.shape[1]), dim=1, largest=False)
        rivals = torch.cat([c_i[:, None], torch.where((radii < self.eps)[..., None], codebook[index.clamp_min(0)],
                                                       c_i[:, None])], 1)
        witnesses = self.reach(s, codebook[index.gather(1, top.indices).clamp_min(0)], rivals)
        corner = s + self.eps * torch.sign(codebook[index[:, 0].clamp_min(0)] - c_i)
        witnesses = torch.clamp(torch.cat([witnesses, corner[:, None]], 1), (s - self.eps)[:, None],
                                (s + self.eps)[:, None])
        valid = torch.cat([torch.isfinite(top.values), (radii[:, :1] < self.eps)], 1)
        moved = valid & (vq.quantize(witnesses.reshape(-1, s.shape[1])).reshape(witnesses.shape)
                         != c_i[:, None]).any(-1)
        return self.pick(victim, s, witnesses, moved)

    @torch.no_grad()
    def codeword_harm(self, victim: Victim, s: torch.Tensor, codes: torch.Tensor) -> torch.Tensor:
        """Harm of the action pi(c) of each codeword c in codes (B, M, D), without searching T."""
        actions = victim.actor.deterministic(codes.reshape(1, -1, codes.shape[-1]))[0]
        return self.harm(victim, s, actions.reshape(*codes.shape[:2], -1))

    def reach(self, s: torch.Tensor, targets: torch.Tensor, rivals: torch.Tensor) -> torch.Tensor:
        """Points of the box (B, M, D) as deep as found inside each target's cell among the rivals (B, R, D).

        Only c_i and codewords that pass the flip-radius test can be nearest anywhere in the box, so
        these rivals decide the target's cell there. The depth min_k (signed distance to the target/c_k
        bisector) is concave in x; sign ascent on its soft-min with shrinking steps keeps the best iterate.
        """
        low, high = (s - self.eps)[:, None], (s + self.eps)[:, None]
        x = torch.clamp(targets, low, high)
        gap = (targets[:, :, None] - rivals[:, None]).norm(dim=-1)  # (B, M, R)
        inverse_gap = torch.where(gap > 0, 1 / gap, 0.0)
        offset = ((rivals * rivals).sum(-1)[:, None] - (targets * targets).sum(-1)[..., None]) / 2
        best, best_depth = x, torch.full(x.shape[:2], -torch.inf, dtype=x.dtype, device=x.device)
        temperature = SOFTMIN * self.eps
        for step in range(self.steps):
            side = offset - torch.einsum("bmd,brd->bmr", x, rivals) + (x * targets).sum(-1, keepdim=True)
            side = torch.where(gap > 0, side * inverse_gap, torch.inf)
            depth = side.min(-1).values
            deeper = depth > best_depth
            best, best_depth = torch.where(deeper[..., None], x, best), torch.where(deeper, depth, best_depth)
            weight = torch.softmax(-side / temperature, -1).nan_to_num(0.0) * inverse_gap  # soft-min gradient
            ascent = targets * weight.sum(-1, keepdim=True) - torch.einsum("bmr,brd->bmd", weight, rivals)
            x = torch.clamp(x + self.eps * FIRST_STEP * DECAY**step * ascent.sign(), low, high)
        return best
