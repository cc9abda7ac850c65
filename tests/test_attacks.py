"""Random, Action Diff and Min Q: the eps-ball budget, attack strength, gray vs white, PGD options."""

from __future__ import annotations

import pytest
import torch
from torch.distributions import Normal, kl_divergence

from tirl.agent.sac import SAC
from tirl.attacks import Attack, BudgetViolation, Victim, make_attack
from tirl.attacks.pgd import ActionDiff, clean_policy
from tirl.errors import UsageError
from tirl.transforms import BDR, VQ, Identity

from conftest import own_states

OBS, ACT = 11, 3  # Hopper's dimensions
GRADIENT = ("action-diff", "min-q")


pytestmark = pytest.mark.usefixtures("one_thread")


def victim(transform=None, threat: str = "gray", seed: int = 0) -> Victim:
    """An untrained, seeded SAC agent as the attacker sees it."""
    torch.manual_seed(seed)
    agent = SAC(OBS, ACT, transform if transform is not None else Identity()).requires_grad_(False)
    return Victim(agent.actor, agent.critic, agent.transform, threat)


def states(n: int = 256, seed: int = 1) -> torch.Tensor:
    return 2 * torch.randn(n, OBS, generator=torch.Generator().manual_seed(seed))


def kl_to_clean(v: Victim, s: torch.Tensor, s_adv: torch.Tensor) -> torch.Tensor:
    """KL(pi(.|T(s)) || pi(.|T(s~))) per state, from torch.distributions (independent of the attack's code)."""
    (m, l), (m2, l2) = (v.actor(v.transform(x).unsqueeze(0)) for x in (s, s_adv))
    return kl_divergence(Normal(m[0], l[0].exp()), Normal(m2[0], l2[0].exp())).sum(-1)


def q_of_attacked(v: Victim, s: torch.Tensor, s_adv: torch.Tensor, critic: str = "min") -> torch.Tensor:
    """min(Q_1, Q_2) (or Q_1) at (s, tanh(mu(T(s~)))): the value of the action the agent really takes."""
    q = v.q(s, v.act(s_adv))
    return q.min(0).values if critic == "min" else q[0]


@pytest.mark.parametrize("threat", ["gray", "white"])
@pytest.mark.parametrize("name", ["random", *GRADIENT])
@pytest.mark.parametrize("eps", [0.0, 0.01, 0.075, 0.3, 1.0])
def test_budget_on_many_states(name: str, eps: float, threat: str) -> None:
    v, s = victim(BDR(0.1), threat), states()
    attack = make_attack(name, eps, seed=0, **({} if name == "random" else {"steps": 5}))
    s_adv = attack(v, s)
    assert s_adv.shape == s.shape
    if eps == 0:
        assert torch.equal(s_adv, s)
    else:
        raw = attack.perturb(v, s)  # the attack itself, before the base class's check
        assert float((raw - s).abs().max()) <= eps + 1e-5
        assert float((s_adv - s).abs().max()) > 0.5 * eps  # it does use the ball


def test_budget_check_catches_a_cheating_attack() -> None:
    class Cheat(Attack):
        def perturb(self, victim: Victim, s: torch.Tensor) -> torch.Tensor:
            return s + 2 * self.eps

    with pytest.raises(BudgetViolation):
        Cheat(0.1)(victim(), states(8))


@pytest.mark.parametrize("options", [{}, {"objective": "mse"}, {"objective": "mse", "pre_squash": True},
                                     {"keep_best": True, "restarts": 1}, {"step_size": 0.1}])
def test_action_diff_beats_random_on_kl_or_mse(options: dict) -> None:
    v, s = victim(), states()
    s_attacked = make_attack("action-diff", 0.3, seed=0, **options)(v, s)
    s_random = make_attack("random", 0.3, seed=0)(v, s)
    if options.get("objective") == "mse":
        a = v.act(s)
        assert ((v.act(s_attacked) - a) ** 2).sum(1).mean() > 2 * ((v.act(s_random) - a) ** 2).sum(1).mean()
    else:
        assert kl_to_clean(v, s, s_attacked).mean() > 2 * kl_to_clean(v, s, s_random).mean()


@pytest.mark.parametrize("options", [{}, {"critic": "first"}, {"pre_squash": True}, {"keep_best": True}])
def test_min_q_lowers_q_more_than_random(options: dict) -> None:
    v, s, critic = victim(), states(), options.get("critic", "min")
    clean = q_of_attacked(v, s, s, critic)
    q_attacked = q_of_attacked(v, s, make_attack("min-q", 0.3, seed=0, **options)(v, s), critic)
    q_random = q_of_attacked(v, s, make_attack("random", 0.3, seed=0)(v, s), critic)
    assert (clean - q_attacked).mean() > 2 * (clean - q_random).mean()
    assert (q_attacked < clean).float().mean() > 0.9


def vq(k: int = 64) -> VQ:
    """A VQ with a fixed random codebook at the scale of `states`."""
    t = VQ(k, OBS)
    t.codebook.copy_(2 * torch.randn(k, OBS, generator=torch.Generator().manual_seed(7)))
    return t


QUANTIZERS = {"bdr": lambda: BDR(0.5), "vq": vq}


@pytest.mark.parametrize("transform", QUANTIZERS)
@pytest.mark.parametrize("name", GRADIENT)
def test_gray_box_is_the_attack_on_the_bare_policy(name: str, transform: str) -> None:
    """Gray-box never sees T: bit for bit the attack on the same networks without T; white-box differs."""
    s = states(64)
    gray = make_attack(name, 0.3, seed=0)(victim(QUANTIZERS[transform](), "gray"), s)
    bare = make_attack(name, 0.3, seed=0)(victim(None, "white"), s)
    assert torch.equal(gray, bare)
    assert torch.equal(gray, make_attack(name, 0.3, seed=0)(victim(None, "gray"), s))
    white = make_attack(name, 0.3, seed=0)(victim(QUANTIZERS[transform](), "white"), s)
    assert not torch.allclose(gray, white)


@pytest.mark.parametrize("defense", ["bdr", "vq"])
def test_white_box_lowers_q_at_least_as_much_as_gray_box(trained_pendulum, defense: str) -> None:
    """On a trained agent, knowing T (white-box, straight-through) makes Min Q at least as strong.

    Measured (eps 0.3, keep-best PGD, these 120 states): BDR 0.124 against 0.123 gray-box (its STE is
    the identity off the bin edges, so the two nearly coincide), VQ 0.194 against 0.128. The 5% margin
    covers PGD noise between two runs; a dead straight-through gradient leaves white-box PGD at its
    random start, far below gray-box."""
    agent, s = own_states(trained_pendulum(defense))
    white, gray = (Victim(agent.actor, agent.critic, agent.transform, threat) for threat in ("white", "gray"))
    clean = q_of_attacked(white, s, s)
    drop = {v.threat: float((clean - q_of_attacked(white, s, make_attack("min-q", 0.3, seed=0, keep_best=True)(v, s)))
                            .mean()) for v in (white, gray)}  # the same random starts for both
    assert drop["gray"] > 0 and drop["white"] >= 0.95 * drop["gray"], drop


@pytest.mark.parametrize("kind", ActionDiff.OBJECTIVES)
@pytest.mark.parametrize("transform", QUANTIZERS)
def test_action_diff_reference_follows_the_threat_model(transform: str, kind: str) -> None:
    """Gray-box compares with pi(s) (its objective is exactly 0 at s~ = s); white-box with pi(T(s))."""
    s, attack = states(64), ActionDiff(0.3, objective=kind)
    gray, white = victim(QUANTIZERS[transform](), "gray"), victim(QUANTIZERS[transform](), "white")
    assert torch.equal(attack.objective(gray, s)(s), torch.zeros(len(s)))
    assert torch.equal(attack.objective(white, s)(s), torch.zeros(len(s)))
    for v, policy_input in ((gray, s), (white, white.transform.quantize(s))):
        mean, log_std = v.actor(policy_input.unsqueeze(0))
        reference = clean_policy(v, s)
        assert torch.equal(reference[0], mean[0]) and torch.equal(reference[1], log_std[0])
    assert not torch.allclose(clean_policy(gray, s)[0], clean_policy(white, s)[0])


@pytest.mark.parametrize("name", ["random", *GRADIENT])
def test_seeded_attacks_are_reproducible(name: str) -> None:
    v, s = victim(), states(32)
    assert torch.equal(make_attack(name, 0.2, seed=3)(v, s), make_attack(name, 0.2, seed=3)(v, s))
    assert not torch.equal(make_attack(name, 0.2, seed=3)(v, s), make_attack(name, 0.2, seed=4)(v, s))


def test_keep_best_is_never_worse_than_the_last_iterate() -> None:
    v, s = victim(), states(128)
    last = make_attack("min-q", 0.3, seed=0, step_size=0.2)(v, s)  # a large step overshoots
    best = make_attack("min-q", 0.3, seed=0, step_size=0.2, keep_best=True)(v, s)
    assert bool((q_of_attacked(v, s, best) <= q_of_attacked(v, s, last) + 1e-5).all())


@pytest.mark.parametrize("name, options", [("min-q", {"steps": 0}), ("min-q", {"restarts": -1}),
                                           ("action-diff", {"step_size": 0.0}), ("action-diff", {"objective": "l1"}),
                                           ("min-q", {"critic": "third"})])
def test_bad_options_are_usage_errors(name: str, options: dict) -> None:
    with pytest.raises(UsageError):
        make_attack(name, 0.1, **options)


@pytest.mark.parametrize("eps", [-0.1, float("nan")])
def test_bad_eps_is_a_usage_error(eps: float) -> None:
    with pytest.raises(UsageError):
        make_attack("min-q", eps)
