"""Robust Sarsa: the critics fit, the regularizer's PGD, a diverged critic, the attack hurts a trained
pendulum, the budget holds, the cache loads."""

from __future__ import annotations

import dataclasses
import io
import math
import sys

import pytest
import torch

from conftest import assert_learned_attack_budget
from tirl.attacks import Victim
from tirl.attacks import robust_sarsa
from tirl.attacks.pgd import PGDConfig
from tirl.attacks.robust_sarsa import (RobustSarsa, SarsaConfig, SarsaCritics, action_penalty, collect,
                                       regularizer_pgd, td_loss, train_critics)
from tirl.attacks.rollout import Transitions, cache_file, run_episodes, victim_digest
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
def prepared(one_thread, pendulum) -> RobustSarsa:
    """A Robust Sarsa attack trained at a small budget."""
    victim, context = pendulum
    attack = RobustSarsa(EPS, seed=0, progress=False, **SMALL)
    attack.prepare(victim, context)
    return attack


def test_training_reduces_td_loss(pendulum) -> None:
    victim, context = pendulum
    config = SarsaConfig(grid=((0.0, 0.0), (10.0, 0.1)), batch_size=128, gamma=0.5)  # TD settles in 300 updates
    generator = torch.Generator().manual_seed(0)
    data = collect(victim, context, config, 2_000, generator)
    a2 = victim.act(data.s2)
    torch.manual_seed(0)
    before = td_loss(train_critics(data, a2, config, 0, generator)[0], data, a2, config.gamma)
    torch.manual_seed(0)
    critics, log = train_critics(data, a2, config, 300, generator)
    after = td_loss(critics, data, a2, config.gamma)
    assert (after < 0.7 * before).all(), (before, after)
    assert log["gap"][0] == 0 and log["gap"][1] > 0  # the gap is logged per critic: none at action eps 0
    assert bool((log["td"] > 0).all())


def random_batch(n: int = 128, obs: int = 11, act: int = 3, seed: int = 1) -> Transitions:
    """Random standardized transitions with actions in [-1, 1] (Hopper's dimensions)."""
    g = torch.Generator().manual_seed(seed)
    return Transitions(torch.randn(n, obs, generator=g), torch.rand(n, act, generator=g) * 2 - 1,
                       torch.randn(n, generator=g), torch.randn(n, obs, generator=g), torch.zeros(n))


def test_the_k_step_regularizer_finds_a_larger_gap_than_one_step() -> None:
    """On one batch and one set of critics, the default k-step inner PGD's gap is at least that of the rule
    it replaces (one sign step of size 1 from a uniform start), for every critic's action eps."""
    torch.manual_seed(0)
    data, critics = random_batch(), SarsaCritics(4, 11, 3, (256, 256)).requires_grad_(False)
    action_eps = torch.tensor([0.02, 0.1, 0.3, 1.0])
    gaps = {}
    for name, pgd in (("one", PGDConfig(steps=1)), ("k", regularizer_pgd(SarsaConfig.reg_steps))):
        torch.manual_seed(3)  # the same uniform start for both
        gaps[name] = action_penalty(critics, data.s, data.a, action_eps, pgd)
    assert SarsaConfig.reg_steps >= 5
    assert bool((gaps["k"] >= gaps["one"]).all()) and gaps["k"].sum() > 1.05 * gaps["one"].sum(), gaps


class Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


@pytest.mark.parametrize("stream, progress, shown", [(Tty, True, True), (Tty, False, False),
                                                     (io.StringIO, True, False)])
def test_progress_bar_only_on_a_terminal_and_when_asked(monkeypatch, stream, progress: bool, shown: bool) -> None:
    monkeypatch.setattr(sys, "stderr", stream())
    data = random_batch(obs=4, act=1)
    config = SarsaConfig(grid=((0.3, 0.1),), batch_size=16, hidden=(8,))
    train_critics(data, data.a, config, 3, torch.Generator().manual_seed(0), progress=progress)
    assert ("robust-sarsa critics" in sys.stderr.getvalue()) is shown


def diverged_ensemble(obs: int, act: int) -> SarsaCritics:
    """Three critics: NaN weights, weights so large that Q overflows, and a healthy one (last)."""
    torch.manual_seed(0)
    critics = SarsaCritics(3, obs, act, (32, 32)).requires_grad_(False)
    for w in critics.parameters():
        w[0] = math.nan
        w[1] *= 1e30
    return critics


def test_a_diverged_critic_is_never_chosen(pendulum) -> None:
    victim, context = pendulum
    attack = RobustSarsa(EPS, seed=0, steps=2, select_episodes=1)
    critics = diverged_ensemble(context.normalizer.dim, victim.actor.act_dim)
    s, a = torch.zeros(1, context.normalizer.dim), torch.zeros(1, victim.actor.act_dim)
    assert not bool(critics.member(1)(s, a).isfinite().all())  # its weights are finite, its Q is not
    index, returns = attack._select(victim, critics, context)
    assert index == 2 and returns[:2].isnan().all() and returns[2].isfinite()
    for w in critics.parameters():
        w[2] = math.nan
    with pytest.raises(RuntimeError, match="every robust-sarsa critic diverged"):
        attack._select(victim, critics, context)


def test_attack_lowers_the_return(prepared, pendulum) -> None:
    attack = prepared
    victim, context = pendulum
    clean = run_episodes(victim, context, SEEDS).returns
    attack.reset(len(SEEDS))
    attacked = run_episodes(victim, context, SEEDS, perturb=lambda s: attack(victim, s))
    assert attacked.returns.mean() < 0.5 * clean.mean(), (clean, attacked.returns, attack.selection)
    assert len(attack.selection["returns"]) == len(SMALL["grid"])


@pytest.mark.parametrize("threat", ["gray", "white"])
def test_budget(prepared, pendulum, threat: str) -> None:
    victim, context = pendulum
    assert_learned_attack_budget(prepared, victim, threat, context.normalizer.dim, "robust-sarsa", EPS)


def never(*args, **kwargs):
    raise AssertionError("the cache was not used")


def test_second_prepare_loads_the_cache_weights_only(prepared, pendulum, weights_only_flags, monkeypatch) -> None:
    attack = prepared
    victim, context = pendulum
    monkeypatch.setattr(robust_sarsa, "collect", never)
    monkeypatch.setattr(robust_sarsa, "train_critics", never)
    again = RobustSarsa(EPS, seed=0, **SMALL)
    with monkeypatch.context() as choice_only:
        choice_only.setattr(RobustSarsa, "_select", never)
        again.prepare(victim, context)  # from the choice file alone
    assert weights_only_flags and all(w is True for w in weights_only_flags)
    assert again.selection == attack.selection
    for a, b in zip(attack.critic.state_dict().values(), again.critic.state_dict().values(), strict=True):
        assert torch.equal(a, b)
    assert len(list(context.cache_dir.glob("robust-sarsa-critics-*.pt"))) == 1
    (choice_file,) = context.cache_dir.glob("robust-sarsa-choice-*.pt")
    assert again.cache_files(victim, context) == [choice_file]  # an export keeps the choice, not the ensemble
    choice_file.unlink()  # the critics cache alone: trained critics are loaded, the selection is rerun
    third = RobustSarsa(EPS, seed=0, **SMALL)
    third.prepare(victim, context)
    assert third.selection == attack.selection and choice_file.exists()


def test_critics_cache_key_follows_the_regularizer(pendulum) -> None:
    """Critics trained under another inner PGD are never reused: its settings are in the key."""
    victim, context = pendulum
    keys = [RobustSarsa(EPS, reg_steps=k)._critics_key(victim, context) for k in (1, 5)]
    assert keys[1]["regularizer_pgd"] == dataclasses.asdict(regularizer_pgd(5))
    assert cache_file(context, "robust-sarsa-critics", keys[0]) != cache_file(context, "robust-sarsa-critics", keys[1])


def test_cache_key_follows_the_victim_and_settings(pendulum) -> None:
    victim, context = pendulum
    digest = victim_digest(victim, context.normalizer)
    changed = Victim(victim.actor, victim.critic, BDR(0.05), victim.threat)
    assert victim_digest(changed, context.normalizer) != digest
    assert cache_file(context, "k", {"a": 1}) != cache_file(context, "k", {"a": 2})
    assert cache_file(context, "k", {"a": 1}) == cache_file(context, "k", {"a": 1})
