"""Exact certificates for the bounded transformations: can any s~ in the l_inf ball change T(s)?

For a standardized state s (B, D) and budget eps, `certified` decides whether T(s~) = T(s) for
every s~ with ||s~ - s||_inf <= eps, so the action provably cannot change; `certified_radius` is
the supremum of the certified eps per state (certified for every eps below it).
- BDR: T acts per coordinate and is monotone in it, so the ball stays in one bin iff the two ends
  s_k - eps and s_k + eps of every coordinate's interval quantize like s_k. Both ends are put
  through the implementation's own rounding, so closed and open bin edges (round half to even,
  floor) are decided as T decides them. The radius is the distance to the nearest bin edge.
- VQ: with c_i the codeword of s, codeword c_j beats c_i somewhere in the ball iff its flip radius
  rho_j = (||s - c_j||^2 - ||s - c_i||^2) / (2 ||c_j - c_i||_1) is below eps (the worst case of a
  linear function over a box is a corner), so the radius is min_j rho_j. Codewords equal to c_i
  give the same T and are skipped. All K codewords are searched in chunks; since
  rho_j >= (||s - c_j|| - ||s - c_i||) / (2 sqrt(D)), codewords far from s are pruned exactly;
  a verdict drops a state from the search at its first codeword that flips within eps, and the exact
  radius first bounds itself by the nearest few codewords' rho_j.
- Identity and the denoisers have no certificate (`certifiable` is False).
"""

from __future__ import annotations

import math

import torch

from tirl.errors import UsageError
from tirl.transforms import BDR, VQ, Transform

CHUNK_ELEMS = 1 << 22  # the largest B x chunk x D block held at once
PRUNE_SLACK = 1e-5  # relative slack on the pruned distances: float error there only costs time
FIRST_CHUNK = 64  # codewords in the verdict's first chunk; each next chunk doubles (capped by CHUNK_ELEMS)
PROBE = 64  # nearest codewords whose flip radii bound the VQ radius before the full search (a k-means
# codebook repeats codewords, which never flip: too few probes can all be copies of the own one)


def certifiable(transform: Transform) -> bool:
    """Whether T has an exact certificate (BDR and VQ do; the identity and denoisers do not)."""
    return isinstance(transform, (BDR, VQ))


def certified(transform: Transform, s: torch.Tensor, eps: float, chunk_elems: int = CHUNK_ELEMS) -> torch.Tensor:
    """(B,) bool: T(s~) == T(s) for every s~ in the eps-ball around each row of s."""
    if isinstance(transform, BDR):
        return bdr_certified(transform, s, eps)
    if isinstance(transform, VQ):
        return vq_certified(transform, s, eps, chunk_elems)
    raise not_certifiable(transform)


def certified_radius(transform: Transform, s: torch.Tensor, chunk_elems: int = CHUNK_ELEMS) -> torch.Tensor:
    """(B,) the largest certified eps per state (a supremum: certified for every smaller eps)."""
    if isinstance(transform, BDR):
        return bdr_radius(transform, s)
    if isinstance(transform, VQ):
        return vq_radius(transform, s, chunk_elems)
    raise not_certifiable(transform)


def not_certifiable(transform: Transform) -> UsageError:
    return UsageError(f"transformation {transform.name!r} has no certificate; certifiable: bdr, vq")


def bdr_certified(bdr: BDR, s: torch.Tensor, eps: float) -> torch.Tensor:
    """Every coordinate's interval [s_k - eps, s_k + eps] quantizes to one bin (T is monotone per coordinate)."""
    s = s.detach()
    return ((bdr.quantize(s - eps) == bdr.quantize(s)) & (bdr.quantize(s + eps) == bdr.quantize(s))).all(dim=1)


def bdr_radius(bdr: BDR, s: torch.Tensor) -> torch.Tensor:
    """min over coordinates of the distance to the nearest bin edge (in float64, returned in s's dtype)."""
    u = s.detach().double() / bdr.bin_width
    if bdr.mode == "round":
        inside = 0.5 - (u - torch.round(u)).abs()
    else:
        frac = u - torch.floor(u)
        inside = torch.minimum(frac, 1 - frac)
    return (inside.min(dim=1).values * bdr.bin_width).to(s.dtype)


def vq_radius(vq: VQ, s: torch.Tensor, chunk_elems: int = CHUNK_ELEMS) -> torch.Tensor:
    """min_j rho_j over all codewords: the nearest few bound it, then one pruned pass makes it exact."""
    s = s.detach()
    return vq_flip_radii(vq, s, 1, probe_radius(vq, s, chunk_elems), chunk_elems)[0][:, 0]


def vq_certified(vq: VQ, s: torch.Tensor, eps: float, chunk_elems: int = CHUNK_ELEMS) -> torch.Tensor:
    """min_j rho_j > eps, searched over K in doubling chunks: a row leaves the search at its first codeword
    with rho_j <= eps, so a refuted row costs a few chunks and only certified rows see all K."""
    s = s.detach()
    codebook = vq.codebook.detach()
    bound = torch.as_tensor(eps, dtype=s.dtype, device=s.device).expand(s.shape[0])
    c_i, band, norms, s_norms = search_terms(vq, s, bound)
    verdict = torch.ones(s.shape[0], dtype=torch.bool, device=s.device)
    open_rows, start, chunk = torch.arange(s.shape[0], device=s.device), 0, FIRST_CHUNK
    while start < vq.K and open_rows.numel():
        end = start + max(1, min(chunk, chunk_elems // (open_rows.numel() * s.shape[1])))
        chunk *= 2
        radii = chunk_radii(s[open_rows], c_i[open_rows], band[open_rows], s_norms[open_rows],
                            codebook[start:end], norms[start:end])
        flipped = (radii <= eps).any(dim=1)
        verdict[open_rows[flipped]] = False
        open_rows, start = open_rows[~flipped], end
    return verdict


def probe_radius(vq: VQ, s: torch.Tensor, chunk_elems: int = CHUNK_ELEMS) -> torch.Tensor:
    """(B,) min rho_j over the PROBE + 1 nearest codewords (the row's own among them, never a flip): an
    upper bound on each row's radius."""
    probe = nearest_codewords(vq.codebook.detach(), s, min(PROBE + 1, vq.K), chunk_elems)
    return flip_radii(vq.codebook.detach(), s, vq.nearest(s), probe).min(dim=1).values


def vq_flip_radii(vq: VQ, s: torch.Tensor, k: int, bound: float | torch.Tensor,
                  chunk_elems: int = CHUNK_ELEMS) -> tuple[torch.Tensor, torch.Tensor]:
    """The k smallest flip radii rho_j <= bound per row and their codeword indices, (B, k) each.

    Entries with no such codeword are inf with index -1. Codewords whose pruning bound exceeds
    `bound` (a float or (B,) per row) are never examined, which is exact for radii <= bound.
    """
    s = s.detach()
    codebook = vq.codebook.detach()
    batch, dim = s.shape
    bound = torch.as_tensor(bound, dtype=s.dtype, device=s.device).expand(batch)
    c_i, band, norms, s_norms = search_terms(vq, s, bound)
    best = torch.full((batch, k), math.inf, dtype=s.dtype, device=s.device)
    best_j = torch.full((batch, k), -1, dtype=torch.long, device=s.device)
    chunk = max(1, chunk_elems // max(batch * dim, 1))
    for start in range(0, vq.K, chunk):
        radii = chunk_radii(s, c_i, band, s_norms, codebook[start:start + chunk], norms[start:start + chunk])
        index = torch.arange(start, start + radii.shape[1], device=s.device).expand(batch, -1)
        best, pick = torch.cat([best, radii], 1).topk(k, dim=1, largest=False)
        best_j = torch.cat([best_j, index], 1).gather(1, pick)
    best_j = torch.where(best <= bound[:, None], best_j, -1)
    return torch.where(best_j >= 0, best, math.inf), best_j


def search_terms(vq: VQ, s: torch.Tensor, bound: torch.Tensor) -> tuple[torch.Tensor, ...]:
    """Each row's codeword c_i, the band ||s - c_i|| + 2 sqrt(D) bound outside which no codeword has a
    flip radius <= bound, and the squared norms of the codewords and of the rows."""
    codebook = vq.codebook.detach()
    c_i = codebook[vq.nearest(s)]
    band = (s - c_i).norm(dim=1) + 2 * math.sqrt(s.shape[1]) * bound
    return c_i, band, (codebook * codebook).sum(1), (s * s).sum(1, keepdim=True)


def chunk_radii(s: torch.Tensor, c_i: torch.Tensor, band: torch.Tensor, s_norms: torch.Tensor,
                block: torch.Tensor, block_norms: torch.Tensor) -> torch.Tensor:
    """(B, chunk) flip radii of the codewords in block; inf where ||s - c_j|| exceeds the row's band (pruned)."""
    dist2 = torch.addmm(block_norms, s, block.T, alpha=-2.0) + s_norms
    slack = PRUNE_SLACK * (s_norms + block_norms + 1)  # float error of the expansion
    rows, cols = torch.nonzero(dist2 <= (band * band)[:, None] + slack, as_tuple=True)
    radii = torch.full(dist2.shape, math.inf, dtype=s.dtype, device=s.device)
    radii[rows, cols] = pair_radii(s[rows], c_i[rows], block[cols])
    return radii


def pair_radii(s: torch.Tensor, c_i: torch.Tensor, c_j: torch.Tensor) -> torch.Tensor:
    """rho = (||s - c_j||^2 - ||s - c_i||^2) / (2 ||c_j - c_i||_1) row-wise; inf where c_j == c_i."""
    margin = ((s - c_j) ** 2).sum(1) - ((s - c_i) ** 2).sum(1)
    l1 = (c_j - c_i).abs().sum(1)
    return torch.where(l1 > 0, margin.clamp_min(0) / (2 * l1), math.inf)


def flip_radii(codebook: torch.Tensor, s: torch.Tensor, i: torch.Tensor, j: torch.Tensor) -> torch.Tensor:
    """rho for the codeword indices j (B, M) against each row's own codeword i (B,): (B, M)."""
    batch, m = j.shape
    rows = torch.arange(batch, device=s.device).repeat_interleave(m)
    return pair_radii(s[rows], codebook[i][rows], codebook[j.flatten()]).reshape(batch, m)


def nearest_codewords(codebook: torch.Tensor, s: torch.Tensor, m: int, chunk_elems: int = CHUNK_ELEMS) -> torch.Tensor:
    """(B, m) indices of the m nearest codewords of each row, chunked over K."""
    batch = s.shape[0]
    norms = (codebook * codebook).sum(1)
    best = torch.full((batch, m), math.inf, dtype=s.dtype, device=s.device)
    best_j = torch.zeros((batch, m), dtype=torch.long, device=s.device)
    chunk = max(1, chunk_elems // max(batch, 1))
    for start in range(0, codebook.shape[0], chunk):
        dist = torch.addmm(norms[start:start + chunk], s, codebook[start:start + chunk].T, alpha=-2.0)
        index = torch.arange(start, start + dist.shape[1], device=s.device).expand(batch, -1)
        best, pick = torch.cat([best, dist], 1).topk(m, dim=1, largest=False)
        best_j = torch.cat([best_j, index], 1).gather(1, pick)
    return best_j
