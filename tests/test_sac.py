"""SAC update: shapes, finite losses, the transformation reaches only the actor, ensemble independence."""

from __future__ import annotations


import pytest
import torch

from tirl.agent.networks import Actor, EnsembleLinear
from tirl.agent.sac import SAC
from tirl.transforms import BDR, VQ, Identity


def batch(E: int, B: int = 32, D: int = 5, A: int = 2, seed: int = 0) -> list[torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return [torch.randn(E, B, D, generator=g), torch.rand(E, B, A, generator=g) * 2 - 1,
            torch.randn(E, B, generator=g), torch.randn(E, B, D, generator=g), torch.zeros(E, B)]


@pytest.mark.parametrize("transform", [Identity(), BDR(0.2), VQ(16, 5), VQ(16, 5, mode="official")])
@pytest.mark.parametrize("E", [1, 3])
def test_update_shapes_and_finite_losses(transform, E: int) -> None:
    torch.manual_seed(0)
    if isinstance(transform, VQ):
        transform.initialize(torch.randn(64, 5))
    agent = SAC(5, 2, transform, ensemble=E)
    for _ in range(3):
        metrics = agent.update(*batch(E))
    assert all(v.shape == (E,) and torch.isfinite(v).all() for v in metrics.values())  # each member's own
    assert agent.act(torch.randn(E, 7, 5), deterministic=True).shape == (E, 7, 2)
    assert agent.critic(torch.randn(E, 7, 5), torch.randn(E, 7, 2)).shape == (E, 2, 7)


@pytest.mark.parametrize("out_features", [1, 6, 256])  # the critics' head (no GEMM), the actor's, a hidden layer
@pytest.mark.parametrize("members", [None, [2, 0]])
def test_ensemble_linear_is_each_members_affine_map(out_features: int, members: list[int] | None) -> None:
    """Output and every gradient match x @ W_e + b_e member by member, whichever kernel computes the layer."""
    torch.manual_seed(0)
    layer = EnsembleLinear(3, 256, out_features)
    chosen = list(range(3)) if members is None else members
    x = torch.randn(len(chosen), 64, 256, requires_grad=True)
    y = layer(x, members=None if members is None else torch.tensor(members))
    g = torch.randn_like(y)
    y.backward(g)
    x_ref = x.detach().clone().requires_grad_()
    w, b = layer.weight.detach().clone().requires_grad_(), layer.bias.detach().clone().requires_grad_()
    ref = torch.stack([x_ref[i] @ w[e] + b[e] for i, e in enumerate(chosen)])
    ref.backward(g)
    assert y.shape == (len(chosen), 64, out_features)
    for got, want in [(y, ref), (x.grad, x_ref.grad), (layer.weight.grad, w.grad), (layer.bias.grad, b.grad)]:
        assert torch.allclose(got, want, atol=1e-4, rtol=1e-4)


def test_tanh_gaussian_log_prob_matches_change_of_variables() -> None:
    torch.manual_seed(0)
    actor = Actor(1, 3, 2)
    x = torch.randn(1, 4000, 3)
    torch.manual_seed(1)
    a, logp = actor.sample(x)
    mean, log_std = actor(x)
    u = torch.atanh(a.clamp(-1 + 1e-6, 1 - 1e-6))
    ref = torch.distributions.Normal(mean, log_std.exp()).log_prob(u).sum(-1) - torch.log(1 - a**2 + 1e-12).sum(-1)
    ok = a.abs().max(-1).values < 0.999
    assert torch.allclose(logp[ok], ref[ok], atol=1e-3)


def test_critic_sees_untransformed_state() -> None:
    """Algorithm 1: T is applied to the actor input only; critic gradients ignore T."""
    torch.manual_seed(0)
    coarse = SAC(5, 2, BDR(100.0))  # T maps every state to 0
    plain = SAC(5, 2, Identity())
    plain.load_state_dict(coarse.state_dict())
    s, a, r, s2, d = batch(1)
    q1 = coarse.critic(s, a)
    assert torch.equal(q1, plain.critic(s, a))
    assert not torch.equal(coarse.act(s, True), plain.act(s, True))
    assert torch.equal(coarse.act(s, True)[0, 0], coarse.act(s, True)[0, 1])  # same T(s) -> same action


def test_ensemble_members_are_independent() -> None:
    """Member 0 of a 2-member ensemble learns the same whatever member 1's data (separate seeds)."""
    torch.manual_seed(0)
    a = SAC(5, 2, Identity(), ensemble=2)
    b = SAC(5, 2, Identity(), ensemble=2)
    b.load_state_dict(a.state_dict())
    data_a, other = batch(2, seed=1), batch(2, seed=2)
    data_b = [torch.cat([x[:1], y[1:]]) for x, y in zip(data_a, other)]
    for _ in range(3):
        torch.manual_seed(7)
        a.update(*data_a)
        torch.manual_seed(7)
        b.update(*data_b)
    s = torch.randn(2, 16, 5)
    act_a, act_b = a.act(s, True), b.act(s, True)
    assert torch.allclose(act_a[0], act_b[0], atol=1e-6)
    assert not torch.allclose(act_a[1], act_b[1])


def test_update_reduces_critic_loss_on_fixed_batch() -> None:
    torch.manual_seed(0)
    agent = SAC(5, 2, Identity())
    data = batch(1, B=256)
    first = float(agent.update(*data)["loss/critic"])
    for _ in range(200):
        last = float(agent.update(*data)["loss/critic"])
    assert last < 0.5 * first


def test_bf16_update_learns_in_fp32_weights_and_keeps_the_transform_exact() -> None:
    torch.manual_seed(0)
    vq = VQ(16, 5)
    vq.initialize(torch.randn(64, 5))
    agent = SAC(5, 2, vq, ensemble=2, bf16=True)
    fixed = batch(2)
    first = float(agent.update(*fixed)["loss/critic"].sum())
    for _ in range(60):
        metrics = agent.update(*fixed)
    assert all(p.dtype == torch.float32 for p in agent.parameters())
    assert all(torch.isfinite(v).all() for v in metrics.values()) and float(metrics["loss/critic"].sum()) < first
    s = torch.randn(2, 9, 5)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        x = agent.policy_input(s)
    assert x.dtype == torch.float32 and torch.equal(x, vq(s))  # nearest codewords exactly, never in bf16
    with torch.autocast("cpu", dtype=torch.bfloat16):
        mean, _ = agent.actor(x)
    assert mean.dtype == torch.float32  # network outputs return to fp32 for the losses
