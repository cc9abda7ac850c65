"""BDR and VQ: values, exact nearest codewords, online k-means, straight-through gradients; test-time T specs."""

from __future__ import annotations

import pytest
import torch

from tirl.errors import UsageError
from tirl.transforms import BDR, VQ, Identity, canonical_spec, from_spec, is_spec, make_transform


def test_bdr_round_is_nearest_bin() -> None:
    s = torch.tensor([[0.0, 0.24, 0.26, -0.26, 0.74]])
    assert torch.allclose(BDR(0.5, "round").quantize(s), torch.tensor([[0.0, 0.0, 0.5, -0.5, 0.5]]))


def test_bdr_floor_is_lower_edge() -> None:
    s = torch.tensor([[0.0, 0.24, 0.26, -0.26, 0.74]])
    assert torch.allclose(BDR(0.5, "floor").quantize(s), torch.tensor([[0.0, 0.0, 0.0, -0.5, 0.5]]))


@pytest.mark.parametrize("mode", ["round", "floor"])
def test_bdr_error_within_bin(mode: str) -> None:
    s = torch.randn(1000, 7) * 3
    err = BDR(0.15, mode).quantize(s) - s
    lo, hi = (-0.075, 0.075) if mode == "round" else (-0.15, 0.0)
    assert err.min() >= lo - 1e-6 and err.max() <= hi + 1e-6


@pytest.mark.parametrize("transform", [BDR(0.3), VQ(16, 5)])
def test_straight_through_gradient_is_identity(transform) -> None:
    if isinstance(transform, VQ):
        transform.initialize(torch.randn(100, 5))
    s = torch.randn(8, 5, requires_grad=True)
    w = torch.randn(8, 5)
    (transform(s) * w).sum().backward()
    assert torch.equal(s.grad, w)


def brute_force_nearest(x: torch.Tensor, codebook: torch.Tensor) -> torch.Tensor:
    return ((x[:, None, :] - codebook[None]) ** 2).sum(-1).argmin(1)


@pytest.mark.parametrize("dim,K", [(4, 1), (4, 300), (11, 5000), (17, 777)])
def test_vq_nearest_is_exact(dim: int, K: int) -> None:
    torch.manual_seed(0)
    vq = VQ(K, dim)
    vq.initialize(torch.randn(10_000, dim))
    x = torch.randn(300, dim)
    idx = vq.nearest(x)
    ref = brute_force_nearest(x, vq.codebook)
    d = lambda i: ((x - vq.codebook[i]) ** 2).sum(1)  # noqa: E731
    assert torch.allclose(d(idx), d(ref), atol=1e-5)
    assert (idx == ref).float().mean() > 0.99


def test_vq_chunked_and_unchunked_agree() -> None:
    torch.manual_seed(1)
    small, big = VQ(5000, 11, chunk_elems=1000), VQ(5000, 11, chunk_elems=1 << 30)
    states = torch.randn(20_000, 11)
    small.initialize(states)
    big.codebook.copy_(small.codebook)
    x = torch.randn(256, 11)
    assert torch.equal(small.nearest(x), big.nearest(x))


def kmeans_objective(vq: VQ, s: torch.Tensor) -> float:
    return float(((vq.quantize(s) - s) ** 2).sum(1).mean())


def test_kmeans_objective_decreases() -> None:
    torch.manual_seed(2)
    centers = torch.randn(20, 6) * 4
    data = centers[torch.randint(20, (20_000,))] + 0.3 * torch.randn(20_000, 6)
    vq = VQ(20, 6, restart_every=50)
    vq.initialize(data[:200])
    before = kmeans_objective(vq, data)
    history = [before]
    for i in range(300):
        vq.learn(data[torch.randint(len(data), (256,))])
        if i % 100 == 99:
            history.append(kmeans_objective(vq, data))
    assert history[-1] < 0.5 * before
    assert history[-1] <= min(history[:-1]) * 1.05


def test_dead_codewords_restart_onto_data() -> None:
    torch.manual_seed(3)
    data = torch.randn(5000, 3)
    vq = VQ(64, 3, restart_every=10)
    vq.initialize(data[:1])  # every codeword the same point: all but one are dead
    for _ in range(40):
        vq.learn(data[torch.randint(len(data), (256,))])
    assert torch.unique(vq.codebook, dim=0).shape[0] > 32


def test_official_vq_trains_by_gradient() -> None:
    torch.manual_seed(4)
    vq = VQ(8, 3, mode="official")
    opt = torch.optim.Adam(vq.parameters(), lr=1e-2)
    s = torch.randn(512, 3) + 5.0
    first = vq.loss(s).item()
    for _ in range(200):
        opt.zero_grad()
        vq.loss(s).backward()
        opt.step()
    assert vq.loss(s).item() < first


def test_vq_state_dict_round_trip() -> None:
    vq = VQ(50, 4)
    vq.initialize(torch.randn(500, 4))
    vq.learn(torch.randn(256, 4))
    other = VQ(50, 4)
    other.load_state_dict(vq.state_dict())
    x = torch.randn(64, 4)
    assert torch.equal(vq(x), other(x))


@pytest.mark.parametrize("defense,kwargs", [("bdr", {"bin_width": 0.0, "codebook_size": 1}),
                                            ("bdr", {"bin_width": -1.0, "codebook_size": 1}),
                                            ("vq", {"bin_width": 1.0, "codebook_size": 0}),
                                            ("jpeg", {"bin_width": 1.0, "codebook_size": 1})])
def test_bad_transform_settings(defense: str, kwargs: dict) -> None:
    with pytest.raises(UsageError):
        make_transform(defense, 4, **kwargs)


def test_identity() -> None:
    s = torch.randn(3, 4)
    assert torch.equal(Identity()(s), s)


@pytest.mark.parametrize("spec, canonical, width, mode", [("bdr:0.1", "bdr:0.1:round", 0.1, "round"),
                                                          ("bdr:0.10:floor", "bdr:0.1:floor", 0.1, "floor"),
                                                          ("bdr:1e-1:round", "bdr:0.1:round", 0.1, "round"),
                                                          ("identity", "identity", None, None)])
def test_a_test_time_spec_names_one_transform(spec: str, canonical: str, width: float | None, mode: str | None) -> None:
    t = from_spec(spec)
    assert is_spec(spec) and canonical_spec(spec) == canonical
    if width is None:
        assert isinstance(t, Identity)
    else:
        s = torch.randn(50, 4)
        assert torch.equal(t(s), BDR(width, mode)(s))


@pytest.mark.parametrize("spec", ["bdr:", "bdr:x", "bdr:0", "bdr:-1", "bdr:inf", "bdr:nan", "bdr:0.1:ceil",
                                  "bdr:0.1:floor:x", "vq:300"])
def test_a_bad_test_time_spec_names_the_valid_syntax(spec: str) -> None:
    assert is_spec(spec)
    with pytest.raises(UsageError, match="valid: identity or bdr:<bin width>\\[:round\\|floor\\]"):
        from_spec(spec)


@pytest.mark.parametrize("name", ["aed", "vaed", "runs/x/denoisers/ae.pt"])
def test_a_denoiser_is_not_a_spec(name: str) -> None:
    assert not is_spec(name)
