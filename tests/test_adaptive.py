"""Adaptive attacks (codeword, bin-flip, random-search): budget, T moved only off certified states, never better
for the agent than no attack, strength vs Min Q, white-box only; `tirl certify`."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from tirl.agent.sac import SAC
from tirl.attacks import ADAPTIVE_ATTACKS, ATTACKS, PAPER_ATTACKS, Victim, attack_class, make_attack
from tirl.certify import certified
from tirl.cli import main
from tirl.errors import UsageError
from tirl.evaluation import EvalSettings, evaluate
from tirl.transforms import BDR, VQ, Identity

from conftest import copy_run, own_states

OBS, ACT = 4, 1  # InvertedPendulum's dimensions

pytestmark = pytest.mark.usefixtures("one_thread")


def synthetic_vq(k: int = 200, seed: int = 0) -> VQ:
    vq = VQ(k, OBS)
    vq.codebook.copy_(torch.randn(k, OBS, generator=torch.Generator().manual_seed(seed)))
    return vq


def untrained(transform, seed: int = 0) -> Victim:
    torch.manual_seed(seed)
    agent = SAC(OBS, ACT, transform).requires_grad_(False)
    return Victim(agent.actor, agent.critic, agent.transform, "gray")


def states(n: int = 64, seed: int = 1) -> torch.Tensor:
    return torch.randn(n, OBS, generator=torch.Generator().manual_seed(seed))


def q_of(v: Victim, s: torch.Tensor, s_adv: torch.Tensor) -> torch.Tensor:
    """min(Q_1, Q_2)(s, tanh(mu(T(s~)))): the value of the action the agent really takes."""
    return v.q(s, v.act(s_adv)).min(0).values


ADAPTIVE_CASES = [("codeword", lambda: synthetic_vq()), ("bin-flip", lambda: BDR(0.25)),
                  ("bin-flip", lambda: BDR(0.25, mode="floor")), ("random-search", lambda: synthetic_vq()),
                  ("random-search", lambda: BDR(0.25)), ("random-search", Identity)]


@pytest.mark.parametrize("name, transform", ADAPTIVE_CASES)
@pytest.mark.parametrize("eps", [0.0, 0.05, 0.3])
def test_budget_holds_and_t_moves_only_when_not_certified(name: str, transform, eps: float) -> None:
    v, s = untrained(transform()), states()
    attack = make_attack(name, eps, **({"seed": 0} if name == "random-search" else {}))
    s_adv = attack(v, s)  # the base class raises BudgetViolation outside the ball
    if eps == 0:
        assert torch.equal(s_adv, s)
        return
    assert float((attack.perturb(v, s) - s).abs().max()) <= eps + 1e-6
    if isinstance(v.transform, Identity):
        assert bool((q_of(v, s, s_adv) <= q_of(v, s, s) + 1e-5).all())
        return
    changed = (v.transform.quantize(s_adv) != v.transform.quantize(s)).any(1)
    safe = certified(v.transform, s, eps)
    assert not bool((changed & safe).any())  # a certified state can never be moved
    assert bool((q_of(v, s, s_adv) <= q_of(v, s, s) + 1e-5).all())  # never better for the agent than s
    assert bool(changed.any())  # the search does move T where it can
    assert eps == 0.3 or 0 < int(safe.sum()) < len(s)  # eps 0.05 exercises both cases


class CleanActionIsWorst(torch.nn.Module):
    """A critic under which every state that changes the agent's action raises Q: Q(s, a) = ||a - pi(T(s))||^2."""

    def __init__(self, victim: Victim):
        super().__init__()
        self.victim = victim

    def forward(self, s: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        """(1, B, D), (1, B, A) -> (1, 2, B), as TwinCritic."""
        q = ((a[0] - self.victim.act(s[0])) ** 2).sum(-1)
        return q.expand(2, -1)[None]


@pytest.mark.parametrize("critic", ["agent", "clean-action-is-worst"])
@pytest.mark.parametrize("name, transform", ADAPTIVE_CASES)
@pytest.mark.parametrize("eps", [0.05, 0.3])
def test_adaptive_attacks_never_help_the_agent(name: str, transform, eps: float, critic: str) -> None:
    """The chosen state's Q is never above the clean state's; where every move raises Q, nothing moves."""
    v, s = untrained(transform()), states()
    if critic == "clean-action-is-worst":
        v = Victim(v.actor, CleanActionIsWorst(v), v.transform, v.threat)
    s_adv = make_attack(name, eps, **({"seed": 0} if name == "random-search" else {}))(v, s)  # budget checked
    assert float((s_adv - s).abs().max()) <= eps + 1e-6
    assert bool((q_of(v, s, s_adv) <= q_of(v, s, s) + 1e-6).all())
    if critic == "clean-action-is-worst":
        assert torch.equal(s_adv, s)


@pytest.mark.parametrize("name, transform", [("codeword", lambda: BDR(0.1)), ("codeword", Identity),
                                             ("bin-flip", lambda: synthetic_vq()), ("bin-flip", Identity)])
def test_attacks_on_the_wrong_transformation_are_usage_errors(name: str, transform) -> None:
    with pytest.raises(UsageError, match="needs an agent"):
        make_attack(name, 0.1)(untrained(transform()), states(4))


@pytest.mark.parametrize("name, options", [("codeword", {"candidates": 0}), ("codeword", {"objective": "kl"}),
                                           ("bin-flip", {"beam": 0}), ("bin-flip", {"rounds": 0}),
                                           ("random-search", {"samples": 0}), ("random-search", {"iterations": 0})])
def test_bad_options_are_usage_errors(name: str, options: dict) -> None:
    with pytest.raises(UsageError):
        make_attack(name, 0.1, **options)


def test_adaptive_attacks_are_registered_apart_from_the_papers() -> None:
    assert set(ADAPTIVE_ATTACKS) == {"codeword", "bin-flip", "random-search"}
    assert all(attack_class(name).threats == ("white",) for name in ADAPTIVE_ATTACKS)  # they always score through T
    assert all(attack_class(name).threats == ("gray", "white") for name in PAPER_ATTACKS)
    assert not set(ADAPTIVE_ATTACKS) & set(PAPER_ATTACKS) and set(PAPER_ATTACKS) | set(ADAPTIVE_ATTACKS) <= set(ATTACKS)


@pytest.mark.parametrize("name, transform", [("codeword", lambda: synthetic_vq()), ("bin-flip", lambda: BDR(0.25))])
def test_action_objective_changes_the_action_more_than_random(name: str, transform) -> None:
    v, s = untrained(transform()), states()
    a = v.act(s)
    searched = (v.act(make_attack(name, 0.3, objective="action")(v, s)) - a).norm(dim=1)
    sampled = (v.act(make_attack("random", 0.3, seed=0)(v, s)) - a).norm(dim=1)
    assert bool((searched >= sampled - 1e-6).all()) and searched.mean() > 1.5 * sampled.mean()


def test_random_search_is_seeded() -> None:
    v, s = untrained(BDR(0.25)), states(16)
    first, again = (make_attack("random-search", 0.2, seed=3)(v, s) for _ in range(2))
    assert torch.equal(first, again)
    assert not torch.equal(first, make_attack("random-search", 0.2, seed=4)(v, s))


@pytest.fixture(scope="module")
def trajectories(trained_pendulum):
    """defense -> (white-box victim, 120 clean states from its own deterministic episode)."""
    def collect(defense: str) -> tuple[Victim, torch.Tensor]:
        agent, s = own_states(trained_pendulum(defense))
        return Victim(agent.actor, agent.critic, agent.transform, "white"), s

    return {defense: collect(defense) for defense in ("bdr", "vq")}


@pytest.mark.parametrize("defense, name", [("bdr", "bin-flip"), ("bdr", "random-search"),
                                           ("vq", "codeword"), ("vq", "random-search")])
def test_adaptive_attacks_lower_q_at_least_as_much_as_min_q(trajectories, defense: str, name: str) -> None:
    v, s = trajectories[defense]
    clean = q_of(v, s, s)
    min_q = clean - q_of(v, s, make_attack("min-q", 0.3, seed=0)(v, s))
    adaptive = clean - q_of(v, s, make_attack(name, 0.3, **({"seed": 0} if name == "random-search" else {}))(v, s))
    assert adaptive.mean() >= min_q.mean() > 0
    assert (adaptive > 0).float().mean() > 0.9


@pytest.mark.parametrize("defense", ["bdr", "vq"])
def test_certify_command_on_a_trained_run(trained_pendulum, capsys, defense: str) -> None:
    run = str(trained_pendulum(defense))
    assert main(["certify", run, "--eps", "0.3", "--episodes", "1", "--max-steps", "60"]) == 0
    assert "certified steps:" in capsys.readouterr().out
    assert main(["certify", run, "--episodes", "2", "--max-steps", "60", "--eps", "0.001", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["steps"] == 120 and 0 <= result["certified"] <= 1
    quantiles = list(result["radius"]["quantiles"].values())
    assert quantiles == sorted(quantiles)
    # the certified fraction at eps = the median radius is about one half (radius is the certified supremum)
    median = result["radius"]["quantiles"]["0.5"]
    assert main(["certify", run, "--episodes", "2", "--max-steps", "60", "--eps", str(median), "--json"]) == 0
    assert abs(json.loads(capsys.readouterr().out)["certified"] - 0.5) <= 0.02


def test_certify_reports_na_for_an_undefended_run(trained_pendulum, capsys) -> None:
    assert main(["certify", str(trained_pendulum("none")), "--episodes", "1", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["certified"] is None


@pytest.mark.parametrize("argv", [["--eps", "-0.1"], ["--eps", "nan"], ["--episodes", "0"], ["--max-steps", "0"]])
def test_certify_bad_input_exits_2(trained_pendulum, capsys, argv: list[str]) -> None:
    assert main(["certify", str(trained_pendulum("bdr")), *argv]) == 2
    assert capsys.readouterr().err.startswith("tirl: error:")


def test_certify_of_a_non_run_exits_2(tmp_path: Path, capsys) -> None:
    assert main(["certify", str(tmp_path)]) == 2
    assert "not a tirl run" in capsys.readouterr().err


def test_evaluate_reports_the_certified_fraction(trained_pendulum, tmp_path: Path) -> None:
    run = copy_run(trained_pendulum("bdr"), tmp_path / "bdr")
    settings = EvalSettings(attacks=("bin-flip", "random-search"), eps=0.01, threats=("white",), episodes=2,
                            max_steps=30)
    (result,) = evaluate([run], settings)
    assert result.natural.certified is None
    flip, search = result.arms
    assert 0 < flip.certified < 1 and 0 < search.certified < 1
    assert flip.unchanged >= flip.certified  # certified steps cannot be moved by any attack
    assert search.unchanged >= search.certified  # certified steps cannot be moved by any attack
    saved = json.loads(next((run / "evals").glob("bin-flip-*.json")).read_text())
    assert saved["certified"] == result.arms[0].certified
    (plain,) = evaluate([copy_run(trained_pendulum("none"), tmp_path / "none")],
                        dataclasses.replace(settings, attacks=("random-search",)))
    assert plain.arms[0].certified is None
    assert np.isfinite(plain.arms[0].mean)
