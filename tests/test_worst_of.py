"""worst-of: per state no component (nor s) scores lower on the critics; eps checked; paired episodes; min-q-strong."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from tirl.attacks import BudgetViolation, Victim, check_budget, make_attack
from tirl.attacks.pgd import PGDConfig
from tirl.attacks.worst_of import WorstOf
from tirl.envs import make_env
from tirl.evaluation import ArmResult, attack_options, episode_seeds, run_arm
from tirl.normalizer import Normalizer
from tirl.run import load_agent

AGENTS = Path(__file__).resolve().parents[1] / "agents" / "InvertedPendulum-v5"
EPS = 0.3  # the InvertedPendulum preset's attack eps
TOL = 1e-5  # the same score computed in batches of another size
CAP = 200  # steps of an attacked episode in the paired-episode test

pytestmark = pytest.mark.usefixtures("one_thread")


def shipped(method: str) -> tuple[Victim, Normalizer]:
    """The shipped pendulum agent as a white-box victim (worst-of's threat model), with its normalizer."""
    agent, normalizer, _ = load_agent(AGENTS / method)
    agent.requires_grad_(False)
    return Victim(agent.actor, agent.critic, agent.transform, "white"), normalizer


def states(victim: Victim, normalizer: Normalizer, n: int = 12) -> torch.Tensor:
    """n standardized states of a clean episode, every 8th step, half of them pushed off the balanced path."""
    env, visited = make_env("InvertedPendulum-v5"), []
    obs, _ = env.reset(seed=3)
    for _ in range(8 * n):
        s = torch.as_tensor(normalizer(obs[None]))
        visited.append(s[0])
        obs, *_ = env.step(victim.act(s)[0].numpy())
    s = torch.stack(visited[::8])
    return s + torch.randn(s.shape, generator=torch.Generator().manual_seed(0)) * 0.5 * (torch.arange(n) % 2)[:, None]


def critic_score(victim: Victim, s: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """min_i Q_i(s, tanh(mu(T(x)))) per row: what worst-of minimizes."""
    return victim.q(s, victim.act(x)).min(0).values


@pytest.mark.parametrize("method, searches", [("sac", {"random-search"}),
                                              ("bdr", {"min-q-gray", "random-search", "bin-flip"}),
                                              ("vq", {"min-q-gray", "random-search", "codeword"})])
def test_the_played_state_scores_lowest_of_every_candidate_and_component(method: str, searches: set[str]) -> None:
    """The chosen state is a candidate and scores <= every candidate, s included. Bin-flip and codeword are
    deterministic and random search shares worst-of's seed, so their standalone attacks propose the very same
    states: worst-of is <= each of them on every state. PGD draws its starts in another order, so against
    Min Q (paper and strong) the claim is on the batch mean (over 3 x 51 best-kept iterates per state)."""
    victim, normalizer = shipped(method)
    s = states(victim, normalizer)
    names, candidates = WorstOf(EPS, seed=0).candidates(victim, s)
    assert set(names) == {"clean", "min-q", "action-diff"} | searches and names.count("min-q") == 3
    chosen = WorstOf(EPS, seed=0)(victim, s)
    assert (candidates == chosen[:, None]).all(-1).any(1).all()
    score = critic_score(victim, s, chosen)
    every = torch.stack([critic_score(victim, s, candidates[:, j]) for j in range(len(names))], 1)
    assert torch.allclose(score, every.min(1).values, rtol=0, atol=TOL)
    assert (score <= every[:, 0] + TOL).all() and (score < every[:, 0] - TOL).any()  # never helps, often hurts
    for name in searches - {"min-q-gray"}:
        alone = make_attack(name, EPS, **({"seed": 0} if name == "random-search" else {}))(victim, s)
        assert (score <= critic_score(victim, s, alone) + TOL).all(), name
    for name in ("min-q", "min-q-strong"):
        assert score.mean() <= critic_score(victim, s, make_attack(name, EPS, seed=0)(victim, s)).mean() + TOL


def test_every_candidate_passes_the_eps_check(monkeypatch) -> None:
    """Each candidate is checked where it is made (candidates() raises), not only the state played."""
    victim, normalizer = shipped("bdr")
    s = states(victim, normalizer, n=4)
    quick = {"seed": 0, "pgd_steps": 3, "search_iterations": 2}
    check_budget(s, WorstOf(EPS, **quick)(victim, s), EPS)
    assert torch.equal(WorstOf(0.0, **quick)(victim, s), s)
    leaky = WorstOf(EPS, **quick)
    monkeypatch.setattr(leaky.searches["bin-flip"], "perturb", lambda victim, s: s + 1.5 * EPS)
    with pytest.raises(BudgetViolation):
        leaky.candidates(victim, s)
    monkeypatch.setattr("tirl.attacks.worst_of.pgd_maximize", lambda f, start, eps, *args: start + 1.5 * eps)
    with pytest.raises(BudgetViolation):
        WorstOf(EPS, **quick).candidates(victim, s)


def test_min_q_strong_is_a_fixed_preset_that_lowers_q_more_than_the_papers_min_q() -> None:
    """The PGD flags of `tirl evaluate` (for the paper's columns) cannot weaken the strong column."""
    assert attack_options("min-q-strong", {"steps": 10, "restarts": 0, "keep_best": False}, 7) == {"seed": 7}
    strong = make_attack("min-q-strong", EPS, seed=0)
    assert strong.config == PGDConfig(steps=50, step_size=2.5 * EPS / 50, restarts=2, keep_best=True)
    assert strong.pre_squash and make_attack("min-q", EPS).config == PGDConfig()  # the paper's protocol stays
    victim, normalizer = shipped("bdr")
    s = states(victim, normalizer)
    paper = critic_score(victim, s, make_attack("min-q", EPS, seed=0)(victim, s))
    assert critic_score(victim, s, strong(victim, s)).mean() < paper.mean()


def test_worst_of_is_reproducible_from_its_seed() -> None:
    victim, normalizer = shipped("vq")
    s = states(victim, normalizer, n=4)
    quick = {"pgd_steps": 5, "search_iterations": 2}
    first, again = (WorstOf(EPS, seed=1, **quick)(victim, s) for _ in range(2))
    assert torch.equal(first, again)


@pytest.mark.parametrize("method, components", [
    ("bdr", ("min-q", "min-q-strong", "action-diff", "random-search", "bin-flip")),
    ("vq", ("min-q", "min-q-strong", "action-diff", "random-search", "codeword"))])
def test_on_paired_episodes_of_a_shipped_agent_no_component_beats_worst_of_by_a_tenth_of_clean(
        method: str, components: tuple[str, ...]) -> None:
    """Per state worst-of's critic value is <= each component's (the test above), but a lower Q is not a lower
    return, so per episode it cannot be guaranteed: on the shipped BDR agent Min Q (strong) ends its episodes a
    few steps before worst-of does (mean 7 against 19 over 4 episodes, clean 1000). What holds is the issue's
    bar: each component's mean return on the same episodes is above worst-of's minus a tenth of the clean
    return, and worst-of breaks the agent (below a tenth of the clean return). The attacked arms stop at
    CAP steps: worst-of's episodes all end before it (so its returns are exact), and a component's capped
    return is at most its full one, so the bound holds for the full episodes too."""
    victim, normalizer = shipped(method)
    seeds = episode_seeds(3)
    envs = [make_env("InvertedPendulum-v5") for _ in seeds]

    def arm(name: str | None, cap: int | None = CAP) -> ArmResult:
        torch.manual_seed(0)
        attack = None if name is None else make_attack(name, EPS, **({} if name in ("bin-flip", "codeword")
                                                                       else {"seed": 12_345}))
        return run_arm(victim, attack, envs, normalizer, seeds, max_steps=cap)

    clean, worst = arm(None, cap=None).mean, arm("worst-of")
    assert max(worst.lengths) < CAP and worst.mean < clean / 10
    for name in components:
        assert worst.mean <= arm(name).mean + clean / 10, name
