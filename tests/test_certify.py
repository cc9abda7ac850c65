"""Exact BDR/VQ certificates against brute-force search of the eps-box in low dimension."""

from __future__ import annotations

import itertools

import pytest
import torch

from tirl.certify import (certifiable, certified, certified_radius, nearest_codewords, vq_flip_radii,
                          vq_radius)
from tirl.errors import UsageError
from tirl.transforms import BDR, VQ, Identity
from tirl.transforms.denoise import AE

GRID = {2: 41, 3: 15}  # grid points per dimension of the brute-force box search (corners included)


def box_points(s: torch.Tensor, eps: float, samples: int = 300, seed: int = 0) -> torch.Tensor:
    """(P, D): a regular grid of the eps-box around s (its corners included) and uniform samples in it."""
    dim = s.shape[0]
    t = torch.linspace(-1, 1, GRID[dim])
    grid = torch.tensor(list(itertools.product(t.tolist(), repeat=dim)))
    noise = torch.rand(samples, dim, generator=torch.Generator().manual_seed(seed)) * 2 - 1
    return s + torch.cat([grid, noise]) * eps


def moved(transform, s: torch.Tensor, eps: float) -> bool:
    """Brute force: does some searched point of the box get a different T than s?"""
    x = box_points(s, eps)
    return bool((transform.quantize(x) != transform.quantize(s[None])).any())


def codebook_vq(k: int, dim: int, seed: int, duplicate: bool = True) -> VQ:
    """A VQ with a random N(0, 1) codebook (one codeword repeated: equal codewords never count as a flip)."""
    vq = VQ(k, dim)
    codebook = torch.randn(k, dim, generator=torch.Generator().manual_seed(seed))
    if duplicate:
        codebook[1] = codebook[0]
    vq.codebook.copy_(codebook)
    return vq


def random_states(n: int, dim: int, seed: int, scale: float = 1.5) -> torch.Tensor:
    return scale * torch.randn(n, dim, generator=torch.Generator().manual_seed(seed))


@pytest.mark.parametrize("mode", ["round", "floor"])
@pytest.mark.parametrize("dim", [2, 3])
def test_bdr_certificate_matches_brute_force(mode: str, dim: int) -> None:
    gen = torch.Generator().manual_seed(dim)
    for trial in range(4):
        bdr = BDR(float(torch.empty(1).uniform_(0.1, 1.0, generator=gen)), mode=mode)
        s = random_states(40, dim, seed=trial)
        eps = float(torch.empty(1).uniform_(0.01, 0.3, generator=gen)) * bdr.bin_width
        verdict = certified(bdr, s, eps)
        assert 0 < int(verdict.sum()) < len(s)  # both cases are exercised
        for row, ok in zip(s, verdict.tolist()):
            assert moved(bdr, row, eps) == (not ok)


@pytest.mark.parametrize("mode, s, eps, expected", [
    ("round", 0.25, 0.25, True),  # [0, 0.5]: 0.5 rounds (half to even) to 0, the state's bin
    ("round", 1.25, 0.25, False),  # [1, 1.5]: 1.5 rounds to 2
    ("round", 0.0, 0.5, True),  # [-0.5, 0.5] is bin 0, closed at both ends
    ("floor", 0.25, 0.25, True),  # [0, 0.5]: floor's bins are closed below
    ("floor", 0.5, 0.5, False),  # [0, 1]: 1 floors to 1
])
def test_bdr_certificate_decides_bin_edges_as_bdr_rounds(mode: str, s: float, eps: float, expected: bool) -> None:
    bdr = BDR(1.0, mode=mode)
    assert bool(certified(bdr, torch.tensor([[s]]), eps)[0]) is expected


@pytest.mark.parametrize("mode", ["round", "floor"])
def test_bdr_radius_is_the_certified_supremum(mode: str) -> None:
    bdr, s = BDR(0.3, mode=mode), random_states(200, 3, seed=5)
    radius = certified_radius(bdr, s)
    assert bool((radius >= 0).all()) and bool((radius <= bdr.bin_width / 2).all())
    for row, r in zip(s[radius > 1e-3], radius[radius > 1e-3].tolist()):
        assert bool(certified(bdr, row[None], r * (1 - 1e-3))[0])
        assert not bool(certified(bdr, row[None], r * (1 + 1e-3))[0])
    assert bool(certified(bdr, s, 0.0).all())


@pytest.mark.parametrize("dim, k", [(2, 6), (2, 30), (3, 20)])
def test_vq_certificate_matches_brute_force(dim: int, k: int) -> None:
    vq, s = codebook_vq(k, dim, seed=k), random_states(40, dim, seed=dim)
    for eps in (0.02, 0.1, 0.3):
        verdict = certified(vq, s, eps)
        for row, ok in zip(s, verdict.tolist()):
            assert moved(vq, row, eps) == (not ok)
    assert 0 < int(certified(vq, s, 0.1).sum()) < len(s)


@pytest.mark.parametrize("dim", [2, 3])
def test_vq_radius_is_tight(dim: int) -> None:
    """Just below the radius no point of the box changes T; just above, a box corner does."""
    vq, s = codebook_vq(15, dim, seed=3), random_states(30, dim, seed=7)
    radius = certified_radius(vq, s)
    assert bool(torch.isfinite(radius).all()) and bool((radius > 0).all())
    corners = torch.tensor(list(itertools.product([-1.0, 1.0], repeat=dim)))
    for row, r in zip(s, radius.tolist()):
        assert not moved(vq, row, r * (1 - 1e-3))
        x = row + corners * r * (1 + 1e-3)
        assert bool((vq.quantize(x) != vq.quantize(row[None])).any())
        assert bool(certified(vq, row[None], r * (1 - 1e-3))[0])
        assert not bool(certified(vq, row[None], r * (1 + 1e-3))[0])


def direct_radius(vq: VQ, s: torch.Tensor) -> torch.Tensor:
    """The certificate's formula over all codewords at once, in float64 (the unchunked, unpruned reference)."""
    c, s = vq.codebook.double(), s.double()
    c_i = c[vq.nearest(s.float())]
    margin = ((s[:, None] - c) ** 2).sum(-1) - ((s - c_i) ** 2).sum(-1)[:, None]
    l1 = (c[None] - c_i[:, None]).abs().sum(-1)
    return torch.where(l1 > 0, margin / (2 * l1), torch.inf).min(1).values


def test_vq_radius_chunked_and_pruned_equals_the_direct_formula() -> None:
    vq, s = codebook_vq(3000, 6, seed=1), random_states(64, 6, seed=2, scale=1.0)
    radius = certified_radius(vq, s)
    assert torch.equal(radius, certified_radius(vq, s, chunk_elems=5000))
    torch.testing.assert_close(radius.double(), direct_radius(vq, s), rtol=1e-4, atol=1e-6)
    full_r, full_j = vq_flip_radii(vq, s, 50, torch.inf)
    chunk_r, chunk_j = vq_flip_radii(vq, s, 50, torch.inf, chunk_elems=5000)
    assert torch.equal(full_r, chunk_r) and torch.equal(full_j, chunk_j)
    pruned_r, pruned_j = vq_flip_radii(vq, s, 50, 0.05)
    keep = full_r <= 0.05
    assert torch.equal(pruned_r[keep], full_r[keep]) and bool(torch.isinf(pruned_r[~keep]).all())
    assert bool((pruned_j[~keep] == -1).all())
    for eps in (0.01, 0.05):
        assert torch.equal(certified(vq, s, eps), radius > eps)


def test_nearest_codewords_are_the_nearest() -> None:
    vq, s = codebook_vq(500, 4, seed=4, duplicate=False), random_states(16, 4, seed=4)
    reference = torch.cdist(s, vq.codebook).topk(5, largest=False).indices
    assert torch.equal(nearest_codewords(vq.codebook, s, 5, chunk_elems=300), reference)
    assert torch.equal(nearest_codewords(vq.codebook, s, 1)[:, 0], vq.nearest(s))


def test_vq_without_a_rival_codeword_is_certified_at_any_eps() -> None:
    vq = VQ(3, 2)
    vq.codebook.copy_(torch.ones(3, 2))
    s = random_states(5, 2, seed=0)
    assert bool(torch.isinf(vq_radius(vq, s)).all()) and bool(certified(vq, s, 10.0).all())


@pytest.mark.parametrize("transform", [Identity(), AE(3)])
def test_identity_and_denoisers_have_no_certificate(transform) -> None:
    assert not certifiable(transform)
    with pytest.raises(UsageError, match="no certificate"):
        certified(transform, torch.zeros(2, 3), 0.1)
    with pytest.raises(UsageError, match="no certificate"):
        certified_radius(transform, torch.zeros(2, 3))
    assert certifiable(BDR(0.1)) and certifiable(VQ(4, 3))


@pytest.mark.parametrize("eps", [0.0, 0.01, 0.05, 0.2, 1.0, 5.0])
def test_vq_certificate_early_exit_agrees_with_the_full_search(eps: float) -> None:
    """A row leaves the doubling-chunk search only once refuted: verdicts equal the full pruned pass's."""
    vq, s = codebook_vq(3000, 6, seed=5), random_states(64, 6, seed=6, scale=1.0)
    full = vq_flip_radii(vq, s, 1, eps)[0][:, 0] > eps
    assert torch.equal(certified(vq, s, eps), full)
    assert torch.equal(certified(vq, s, eps, chunk_elems=5000), full)
