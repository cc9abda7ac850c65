"""The Voronoi-cell codebook index: exact nearest codewords, kept in step by k-means updates and restarts."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tirl.envs import make_env
from tirl.transforms import VQ
from tirl.transforms.vq_index import CodebookIndex, brute_force_nearest

OLD_VQ_KEYS = {"codebook", "counts", "usage", "steps", "initialized"}  # a kmeans VQ state_dict before the index


@pytest.fixture(scope="module")
def hopper_states() -> torch.Tensor:
    """4,000 standardized Hopper-v5 states from a random policy: clustered, low intrinsic dimension."""
    env, rng = make_env("Hopper-v5", seed=0), np.random.default_rng(0)
    obs, _ = env.reset(seed=0)
    states = []
    for _ in range(4000):
        states.append(obs)
        obs, _, term, trunc, _ = env.step(rng.uniform(-1, 1, 3).astype(np.float32))
        if term or trunc:
            obs, _ = env.reset()
    x = torch.as_tensor(np.asarray(states), dtype=torch.float32)
    return (x - x.mean(0)) / (x.std(0) + 1e-8)


def assert_nearest(found: torch.Tensor, x: torch.Tensor, codebook: torch.Tensor) -> None:
    """found is a nearest codeword of each row: no codeword is nearer (float64 distances, ties allowed)."""
    exact = brute_force_nearest(x.double(), codebook.double())
    d_found = ((x.double() - codebook.double()[found]) ** 2).sum(1)
    d_exact = ((x.double() - codebook.double()[exact]) ** 2).sum(1)
    assert torch.all(d_found <= d_exact * (1 + 1e-6) + 1e-9), (d_found - d_exact).max()


@pytest.mark.parametrize("cells", [1, 37, 400])
def test_index_equals_brute_force_on_random_data(cells: int) -> None:
    gen = torch.Generator().manual_seed(cells)
    codebook = torch.randn(20_000, 11, generator=gen)
    x = torch.cat([torch.randn(1000, 11, generator=gen), 30 * torch.randn(20, 11, generator=gen)])  # some far away
    found = CodebookIndex(codebook, cells=cells).search(x)
    # Gaussian data has no ties: the indices themselves agree, whatever the brute force's chunking
    assert torch.equal(found, brute_force_nearest(x, codebook, chunk_elems=1 << 12))
    assert torch.equal(found, brute_force_nearest(x, codebook, chunk_elems=1 << 30))


def test_index_exact_on_states_with_repeated_codewords(hopper_states: torch.Tensor) -> None:
    gen = torch.Generator().manual_seed(0)
    codebook = hopper_states[torch.randint(3000, (30_000,), generator=gen)]  # K > distinct states: repeats
    x = hopper_states[3000:] + 0.01 * torch.randn(1000, 11, generator=gen)
    assert_nearest(CodebookIndex(codebook).search(x), x, codebook)
    assert_nearest(CodebookIndex(codebook).search(hopper_states[:500]), hopper_states[:500], codebook)


def test_index_follows_row_updates_and_keeps_voronoi_cells() -> None:
    gen = torch.Generator().manual_seed(1)
    codebook = torch.randn(5000, 6, generator=gen)
    index = CodebookIndex(codebook, cells=50)
    for step in range(30):  # small k-means-like moves and, every 10th step, long jumps (restarts)
        ids = torch.randperm(5000, generator=gen)[:256]
        scale = 3.0 if step % 10 == 9 else 0.05
        codebook[ids] += scale * torch.randn(256, 6, generator=gen)
        index.update(ids, codebook[ids])
    x = torch.randn(2000, 6, generator=gen)
    assert torch.equal(index.search(x), brute_force_nearest(x, codebook))
    centroids = torch.from_numpy(index.centroids64)
    nearest_centroid = torch.cdist(codebook.double(), centroids).argmin(1)
    assert torch.equal(torch.from_numpy(index.cell_of), nearest_centroid)
    assert index.counts.sum() == 5000
    from_centroid = (codebook.double() - centroids[nearest_centroid]).norm(dim=1)
    assert torch.all(from_centroid <= torch.from_numpy(index.radius)[nearest_centroid] + 1e-9)  # the radius bound holds


def test_vq_index_stays_exact_through_kmeans_and_restarts(hopper_states: torch.Tensor) -> None:
    vq = VQ(20_000, 11, restart_every=10, index_min=1)
    vq.initialize(hopper_states[:4000])
    vq.nearest(hopper_states[:1])  # builds the index
    index = vq._index
    gen = torch.Generator().manual_seed(2)
    batch = lambda: hopper_states[torch.randint(4000, (256,), generator=gen)]  # noqa: E731
    for _ in range(40):
        vq.learn(batch())
    assert vq._index is index  # kept in step row by row (moves and restarts), never rebuilt
    hidden = int((index.cell_of == -2).sum())
    assert hidden > 0 and index.counts.sum() + hidden == 20_000  # duplicates still chained, none lost
    assert_nearest(vq.nearest(hopper_states), hopper_states, vq.codebook)
    for _ in range(110):  # off-codebook states pull duplicates apart until the cells are outgrown and rebuilt
        vq.learn(batch() + 0.05 * torch.randn(256, 11, generator=gen))
    assert vq._index is not index
    assert_nearest(vq.nearest(hopper_states), hopper_states, vq.codebook)
    brute = VQ(20_000, 11, index_min=10**9)
    brute.load_state_dict(vq.state_dict())
    err = lambda t: ((t.quantize(hopper_states) - hopper_states) ** 2).sum(1)  # noqa: E731
    assert torch.all(err(vq) <= err(brute) + 1e-5)  # brute force's float32 expansion may lose near-ties


def test_vq_rebuilds_index_after_outside_edits(hopper_states: torch.Tensor) -> None:
    vq = VQ(10_000, 11, index_min=1)
    vq.initialize(hopper_states)
    x = 5.0 + torch.zeros(1, 11)
    vq.nearest(x)
    vq.codebook[1234] = x[0]  # an in-place edit the index did not see
    assert int(vq.nearest(x)[0]) == 1234


def test_old_vq_checkpoint_loads_into_indexed_vq(hopper_states: torch.Tensor) -> None:
    old = VQ(10_000, 11, index_min=10**9)  # the brute-force path, as before the index existed
    old.initialize(hopper_states)
    old.learn(hopper_states[:256])
    state = old.state_dict()
    assert set(state) == OLD_VQ_KEYS
    new = VQ(10_000, 11, index_min=1)
    new.load_state_dict(state)
    assert set(new.state_dict()) == OLD_VQ_KEYS
    assert torch.equal(new(hopper_states), old(hopper_states))


def test_running_usage_stats_match_a_full_recount() -> None:
    gen = torch.Generator().manual_seed(3)
    vq = VQ(300, 4, restart_every=7)
    vq.initialize(torch.randn(1000, 4, generator=gen))
    for _ in range(10):
        stats = vq.learn(torch.randn(256, 4, generator=gen))
        if vq.usage.sum() == 0:  # just restarted: usage cleared
            assert stats["vq/perplexity"] == 0.0
            continue
        p = vq.usage / vq.usage.sum()
        assert stats["vq/perplexity"] == pytest.approx(float((-(p[p > 0] * p[p > 0].log()).sum()).exp()), rel=1e-5)
        assert stats["vq/active_fraction"] == pytest.approx(float((vq.usage > 0).float().mean()))
