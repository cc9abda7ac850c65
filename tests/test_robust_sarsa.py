"""Robust Sarsa: the critics fit, the attack hurts a trained pendulum, the budget holds, the cache loads."""

from __future__ import annotations

import time

import pytest
import torch

from tirl.attacks import Victim, make_attack
from tirl.attacks.robust_sarsa import RobustSarsa, SarsaConfig, collect, td_loss, train_critics
from tirl.attacks.rollout import cache_file, run_episodes, victim_digest
from tirl.transforms import BDR

# The fixture agent (stopped as soon as it balances) resists every gradient attack at the paper's
# eps 0.3 (Action Diff, Min Q and RS all leave it at 1000) and falls to all of them at 0.6; Random
# leaves it at 1000 even at 0.6, so a drop at 0.6 still needs a directed attack.
EPS = 0.6
SEEDS = [12_345 + i for i in range(3)]
SMALL = {"data_steps": 5_000, "updates": 500, "batch_size": 64, "grid": ((0.3, 0.1), (10.0, 0.1)),
         "select_episodes": 1}


pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def prepared(one_thread, pendulum):
    """A Robust Sarsa attack trained at a small budget, and the seconds it took."""
    victim, context = pendulum
    attack = RobustSarsa(EPS, seed=0, **SMALL)
    start = time.perf_counter()
    attack.prepare(victim, context)
    return attack, time.perf_counter() - start


def test_training_reduces_td_loss(pendulum) -> None:
    victim, context = pendulum
    config = SarsaConfig(grid=((0.0, 0.0), (10.0, 0.1)), batch_size=128, gamma=0.5)  # TD settles in 300 updates
    generator = torch.Generator().manual_seed(0)
    data = collect(victim, context, config, 2_000, generator)
    a2 = victim.act(data.s2)
    torch.manual_seed(0)
    before = td_loss(train_critics(data, a2, config, 0, generator), data, a2, config.gamma)
    torch.manual_seed(0)
    after = td_loss(train_critics(data, a2, config, 300, generator), data, a2, config.gamma)
    assert (after < 0.7 * before).all(), (before, after)


def test_attack_lowers_the_return(prepared, pendulum) -> None:
    attack, _ = prepared
    victim, context = pendulum
    clean = run_episodes(victim, context, SEEDS).returns
    attack.reset(len(SEEDS))
    attacked = run_episodes(victim, context, SEEDS, perturb=lambda s: attack(victim, s))
    assert attacked.returns.mean() < 0.5 * clean.mean(), (clean, attacked.returns, attack.selection)
    assert len(attack.selection["returns"]) == len(SMALL["grid"])


@pytest.mark.parametrize("threat", ["gray", "white"])
def test_budget(prepared, pendulum, threat: str) -> None:
    attack, _ = prepared
    victim, context = pendulum
    v = Victim(victim.actor, victim.critic, BDR(0.05), threat)
    s = 3 * torch.randn(64, context.normalizer.dim, generator=torch.Generator().manual_seed(1))
    raw = attack.perturb(v, s)  # before the base class's check
    assert float((raw - s).abs().max()) <= EPS + 1e-5
    assert float((raw - s).abs().max()) > 0.5 * EPS
    assert torch.equal(make_attack("robust-sarsa", 0.0)(v, s), s)


def test_second_prepare_loads_the_cache_weights_only(prepared, pendulum, weights_only_flags) -> None:
    attack, first_seconds = prepared
    victim, context = pendulum
    again = RobustSarsa(EPS, seed=0, **SMALL)
    start = time.perf_counter()
    again.prepare(victim, context)
    seconds = time.perf_counter() - start
    assert seconds < 0.2 * first_seconds, (seconds, first_seconds)
    assert weights_only_flags and all(w is True for w in weights_only_flags)
    assert again.selection == attack.selection
    for a, b in zip(attack.critic.state_dict().values(), again.critic.state_dict().values(), strict=True):
        assert torch.equal(a, b)
    assert len(list(context.cache_dir.glob("robust-sarsa-critics-*.pt"))) == 1
    assert len(list(context.cache_dir.glob("robust-sarsa-choice-*.pt"))) == 1


def test_cache_key_follows_the_victim_and_settings(pendulum) -> None:
    victim, context = pendulum
    digest = victim_digest(victim, context.normalizer)
    changed = Victim(victim.actor, victim.critic, BDR(0.05), victim.threat)
    assert victim_digest(changed, context.normalizer) != digest
    assert cache_file(context, "k", {"a": 1}) != cache_file(context, "k", {"a": 2})
    assert cache_file(context, "k", {"a": 1}) == cache_file(context, "k", {"a": 1})
