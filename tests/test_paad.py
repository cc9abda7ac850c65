"""PA-AD: the actor follows the director, threat models, a short training hurts a trained pendulum,
the budget holds, the cache loads weights-only."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from conftest import assert_learned_attack_budget
from tirl.agent.sac import SAC
from tirl.attacks import AttackContext, Victim
from tirl.attacks import paad
from tirl.attacks.paad import PAAD, DirectorVecEnv, steer
from tirl.attacks.pgd import PGDConfig
from tirl.attacks.rollout import run_episodes
from tirl.checkpoint import load_torch
from tirl.errors import UsageError
from tirl.normalizer import Normalizer
from tirl.transforms import BDR, Identity, Transform

# At the paper's eps 0.3 the fixture agent resists every gradient attack (see test_robust_sarsa.py).
EPS = 0.6
SEEDS = [12_345 + i for i in range(3)]
SHORT = {"director_steps": 4_096}


pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def prepared(one_thread, pendulum) -> PAAD:
    """A PA-AD director trained briefly (and cached in the context's cache directory)."""
    victim, context = pendulum
    attack = PAAD(EPS, seed=0, **SHORT)
    attack.prepare(victim, context)
    return attack


def untrained_victim(transform: Transform, threat: str) -> Victim:
    torch.manual_seed(0)
    agent = SAC(4, 1, transform).requires_grad_(False)
    return Victim(agent.actor, agent.critic, agent.transform, threat)


def alignment(victim: Victim, s: torch.Tensor, s_adv: torch.Tensor, d: torch.Tensor) -> torch.Tensor:
    """cos(delta, d) + ||delta|| of the pre-squash mean change, computed independently of the actor."""
    with torch.no_grad():
        delta = victim.mean(s_adv)[0] - victim.mean(s)[0]
        return torch.nn.functional.cosine_similarity(delta, d, dim=-1) + delta.norm(dim=-1)


def test_actor_ascends_the_directors_objective() -> None:
    """It must beat a random point of the ball on cos + norm (the released code's sign would lose)."""
    torch.manual_seed(0)
    agent = SAC(11, 3, Identity()).requires_grad_(False)
    victim = Victim(agent.actor, agent.critic, agent.transform, "gray")
    s, d = torch.randn(256, 11), torch.randn(256, 3)
    steered = steer(victim, s, d, 0.1, PGDConfig())
    random = s + 0.1 * (2 * torch.rand(s.shape) - 1)
    assert float((steered - s).abs().max()) <= 0.1 + 1e-6
    assert alignment(victim, s, steered, d).mean() > alignment(victim, s, random, d).mean() + 0.3
    delta = victim.mean(steered)[0] - victim.mean(s)[0]
    assert torch.nn.functional.cosine_similarity(delta, d, dim=-1).mean() > 0.5


@pytest.mark.parametrize("threat", ["gray", "white"])
def test_director_env_follows_the_threat_model(threat: str) -> None:
    """Gray-box: the director trains against the policy without T; white-box: through T."""
    victim = untrained_victim(BDR(100.0), threat)  # T maps every state near the origin to 0
    normalizer = Normalizer(4)
    normalizer.freeze()
    env = DirectorVecEnv(AttackContext("InvertedPendulum-v5", normalizer, cache_dir=None), victim, 0.0, PGDConfig(), 2)
    actions, step = [], env.envs[0].step
    env.envs[0].step = lambda a: actions.append(np.array(a)) or step(a)
    env.seed(0)
    env.reset()
    for _ in range(5):
        env.step_async(np.ones((2, 1), np.float32))
        _, rewards, _, _ = env.step_wait()
        assert np.all(rewards == -1.0)  # minus the pendulum's +1 per step alive
    env.close()
    through_t = torch.tanh(victim.actor(torch.zeros(1, 1, 4))[0][0, 0]).numpy()
    assert all(np.allclose(a, through_t) for a in actions) == (threat == "white")


def test_short_training_lowers_the_return(prepared, pendulum) -> None:
    attack = prepared
    victim, context = pendulum
    clean = run_episodes(victim, context, SEEDS).returns
    attack.reset(len(SEEDS))
    attacked = run_episodes(victim, context, SEEDS, perturb=lambda s: attack(victim, s))
    assert attacked.returns.mean() < 0.5 * clean.mean(), (clean, attacked.returns)


@pytest.mark.parametrize("threat", ["gray", "white"])
def test_budget(prepared, pendulum, threat: str) -> None:
    victim, context = pendulum
    assert_learned_attack_budget(prepared, victim, threat, context.normalizer.dim, "pa-ad", EPS)


def test_second_prepare_loads_the_cache_weights_only(prepared, pendulum, weights_only_flags, monkeypatch) -> None:
    """The cache is used, structurally: training the director (or building its PPO) raises."""
    attack = prepared
    victim, context = pendulum

    def no_training(*args, **kwargs):
        raise AssertionError("a cached director must not be retrained")

    monkeypatch.setattr(paad, "train_director", no_training)
    monkeypatch.setattr(paad, "PPO", no_training)
    again = PAAD(EPS, seed=0, **SHORT)
    again.prepare(victim, context)
    assert weights_only_flags and all(w is True for w in weights_only_flags)
    for a, b in zip(attack.director.state_dict().values(), again.director.state_dict().values(), strict=True):
        assert torch.equal(a, b)
    s = torch.randn(8, context.normalizer.dim)
    assert torch.equal(attack.direction(s), again.direction(s))
    assert list(context.cache_dir.glob("pa-ad-*.pt")) == again.cache_files(victim, context)  # what an export keeps
    [cached] = again.cache_files(victim, context)
    slim = PAAD(EPS, seed=0, **SHORT)  # as an export ships it: the same directions without PPO's value function
    slim.use(paad.without_value_function(load_torch(cached)["director"]), context.normalizer.dim, victim.actor.act_dim)
    assert torch.equal(slim.direction(s), attack.direction(s))
    with pytest.raises(UsageError, match="not a pa-ad director state"):
        slim.use({"obs_mean": torch.zeros(context.normalizer.dim)}, context.normalizer.dim, victim.actor.act_dim)
    other = PAAD(EPS / 2, seed=0, **SHORT)  # another key misses the cache: the patched training runs and raises
    with pytest.raises(AssertionError, match="must not be retrained"):
        other.prepare(victim, context)
