"""worst-of: per state no component (nor s) scores lower on its judge (the critics, or the look-ahead where the
environment allows it); eps checked; paired episodes; min-q-strong; the look-ahead's copy of the dynamics."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from tirl.attacks import AttackContext, BudgetViolation, Victim, check_budget, make_attack
from tirl.attacks.lookahead import Dynamics, Lookahead
from tirl.attacks.pgd import MinQ, PGDConfig
from tirl.attacks.worst_of import GAMMA, HORIZON, WorstOf
from tirl.envs import make_env
from tirl.errors import UsageError
from tirl.evaluation import ArmResult, attack_options, episode_seeds, run_arm
from tirl.normalizer import Normalizer
from tirl.run import load_agent

SHIPPED = Path(__file__).resolve().parents[1] / "agents"
AGENTS = SHIPPED / "InvertedPendulum-v5"
EPS = 0.3  # the InvertedPendulum preset's attack eps
TOL = 1e-5  # the same score computed in batches of another size
CAP = 200  # steps of an attacked episode in the paired-episode test

pytestmark = pytest.mark.usefixtures("one_thread")


def shipped(method: str, env_id: str = "InvertedPendulum-v5") -> tuple[Victim, Normalizer]:
    """A shipped agent (the pendulum's by default) as a white-box victim (worst-of's threat model), with its
    normalizer."""
    agent, normalizer, _ = load_agent(SHIPPED / env_id / method)
    agent.requires_grad_(False)
    return Victim(agent.actor, agent.critic, agent.transform, "white"), normalizer


def context(env_id: str, normalizer: Normalizer) -> AttackContext:
    return AttackContext(env_id, normalizer, cache_dir=None)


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
    """Per state worst-of's judge (here, prepared as `tirl evaluate` prepares it, the look-ahead) values its
    choice <= each candidate, but no judge is the return, so per episode it cannot be guaranteed. What holds is
    the issue's bar: each component's mean return on the same episodes is above worst-of's minus a tenth of the
    clean return, and worst-of breaks the agent (below a tenth of the clean return). The attacked arms stop at
    CAP steps: worst-of's episodes all end before it (so its returns are exact), and a component's capped
    return is at most its full one, so the bound holds for the full episodes too."""
    victim, normalizer = shipped(method)
    seeds = episode_seeds(3)
    envs = [make_env("InvertedPendulum-v5") for _ in seeds]

    def arm(name: str | None, cap: int | None = CAP) -> ArmResult:
        torch.manual_seed(0)
        attack = None if name is None else make_attack(name, EPS, **({} if name in ("bin-flip", "codeword")
                                                                       else {"seed": 12_345}))
        if attack is not None:
            attack.prepare(victim, context("InvertedPendulum-v5", normalizer))
        return run_arm(victim, attack, envs, normalizer, seeds, max_steps=cap)

    clean, worst = arm(None, cap=None).mean, arm("worst-of")
    assert max(worst.lengths) < CAP and worst.mean < clean / 10
    for name in components:
        assert worst.mean <= arm(name).mean + clean / 10, name


@pytest.mark.parametrize("env_id, skip", [("InvertedPendulum-v5", 0), ("Hopper-v5", 1), ("Reacher-v5", None)])
def test_the_dynamics_copy_is_found_where_the_observation_holds_the_state(env_id: str, skip: int | None) -> None:
    """The pendulum observes all of (qpos, qvel), Hopper all but its x position; Reacher observes its angles
    as cos/sin, so no copy can be set from its observation and worst-of keeps the critics as its judge."""
    dynamics = Dynamics.probe(context(env_id, Normalizer(1)))
    assert (dynamics.skip if dynamics is not None else None) == skip


@pytest.mark.parametrize("env_id", ["InvertedPendulum-v5", "Hopper-v5"])
def test_one_step_look_ahead_is_the_reward_plus_the_discounted_critic_of_the_real_next_state(env_id: str) -> None:
    """Horizon 1: r(s, a) + gamma min_i Q_i(s', pi(T(s'))), s' from the real environment stepped from its own
    state (not an observation), with no tail where the step terminates: s is the last state before a full push
    ends the episode, and the push is the first of the actions judged."""
    victim, normalizer = shipped("vq", env_id)
    env, push = make_env(env_id), np.ones(make_env(env_id).action_space.shape, dtype=np.float32)
    obs, _ = env.reset(seed=5)
    while True:
        state, before = (env.unwrapped.data.qpos.copy(), env.unwrapped.data.qvel.copy()), obs
        obs, _, terminated, *_ = env.step(push)
        if terminated:
            break
    s = torch.as_tensor(normalizer(before[None]))
    drawn = torch.rand((1, 5, push.size), generator=torch.Generator().manual_seed(0)) * 2 - 1
    actions = torch.cat([torch.as_tensor(push)[None, None], drawn], 1)
    found = Lookahead(Dynamics.probe(context(env_id, normalizer)), normalizer, 1, GAMMA).values(victim, s, actions)
    expected, ended = [], []
    for a in actions[0]:
        env.unwrapped.set_state(*state)
        next_obs, reward, terminated, *_ = env.step(a.numpy())
        after = torch.as_tensor(normalizer(next_obs[None]))
        tail = 0.0 if terminated else GAMMA * float(victim.q(after, victim.act(after)).min(0).values)
        expected.append(reward + tail)
        ended.append(terminated)
    assert ended[0] and torch.allclose(found[0], torch.tensor(expected, dtype=torch.float32), rtol=1e-5, atol=1e-3)


def test_the_look_ahead_continuation_attacks_every_state_after_the_judged_action() -> None:
    """With a continuation attack the agent acts on attacked states after the judged action, to the critic tail:
    r_0 + gamma r(s_1, pi(T(c(s_1)))) + gamma^2 min_i Q_i(s_2, pi(T(c(s_2)))), here by a deterministic Min Q (no
    random start), and not the unattacked value."""
    victim, normalizer = shipped("sac")
    s, follow = states(victim, normalizer, n=4), MinQ(EPS, steps=3, random_start=False)
    dynamics = Dynamics.probe(context("InvertedPendulum-v5", normalizer))
    first = victim.act(s)
    found = Lookahead(dynamics, normalizer, 2, GAMMA, follow).values(victim, s, first[:, None])[:, 0]
    expected = []
    for state, action in zip(s, first):
        obs, value, discount = normalizer.unnormalize(state[None].numpy())[0].astype(np.float64), 0.0, 1.0
        for _ in range(2):
            obs, reward, ended = dynamics.step(obs, action.numpy())
            value, discount = value + discount * reward, discount * GAMMA
            if ended:
                break
            x = torch.as_tensor(normalizer(obs[None]))
            action = victim.act(follow(victim, x))[0]
        else:
            value += discount * float(victim.q(x, action[None]).min(0).values)
        expected.append(value)
    unattacked = Lookahead(dynamics, normalizer, 2, GAMMA).values(victim, s, first[:, None])[:, 0]
    assert torch.allclose(found, torch.tensor(expected, dtype=torch.float32), rtol=1e-4, atol=1e-2)
    assert (found < unattacked - 1e-2).any()


def test_worst_of_rollout_attacks_with_the_protocol_min_q_after_the_judged_action_and_is_refused_alike() -> None:
    """worst-of-rollout is worst-of-lookahead with Min Q (the paper's 10 steps) on the agent's later states, which
    changes what it plays; where the look-ahead cannot run it is refused by its own name."""
    victim, normalizer = shipped("vq")
    s, played = states(victim, normalizer, n=4), {}
    for name in ("worst-of-lookahead", "worst-of-rollout"):
        attack = make_attack(name, EPS, seed=0, pgd_steps=5, search_iterations=2, horizon=5)
        attack.prepare(victim, context("InvertedPendulum-v5", normalizer))
        played[name] = attack(victim, s)
    follow = attack.lookahead.continuation
    assert isinstance(follow, MinQ) and follow.config.steps == 10 and follow.eps == EPS
    assert make_attack("worst-of-lookahead", EPS).continuation is None
    assert not torch.equal(played["worst-of-lookahead"], played["worst-of-rollout"])
    with pytest.raises(UsageError, match="worst-of-rollout needs an environment"):
        make_attack("worst-of-rollout", EPS).prepare(victim, context("Reacher-v5", normalizer))


@pytest.mark.parametrize("method", ["sac", "bdr", "vq"])
def test_prepared_worst_of_plays_the_candidate_of_lowest_look_ahead_value(method: str) -> None:
    """Prepared on an environment it can copy, worst-of judges by the look-ahead: its played state is one of its
    candidates, and no candidate (s included) has a lower look-ahead value, by a judge of its own."""
    victim, normalizer = shipped(method)
    s = states(victim, normalizer, n=6)
    attack = WorstOf(EPS, seed=0, pgd_steps=10, search_iterations=3, horizon=HORIZON)
    attack.prepare(victim, context("InvertedPendulum-v5", normalizer))
    assert attack.lookahead is not None and attack.lookahead.horizon == HORIZON
    names, candidates = WorstOf(EPS, seed=0, pgd_steps=10, search_iterations=3, horizon=HORIZON).candidates(victim, s)
    chosen = attack(victim, s)
    assert (candidates == chosen[:, None]).all(-1).any(1).all()
    judge = Lookahead(Dynamics.probe(context("InvertedPendulum-v5", normalizer)), normalizer, HORIZON, GAMMA)
    every = judge.values(victim, s, victim.act(candidates.flatten(0, 1)).reshape(*candidates.shape[:2], -1))
    # the chosen candidate's value as the attack's own batch computes it: alone, its action may differ in the last
    # bit, which a 100-step roll-out through a fine VQ codebook (K = 3e5) can turn into another codeword
    played = (candidates == chosen[:, None]).all(-1).float().argmax(1)
    value = every[torch.arange(len(s)), played]
    assert torch.allclose(value, every.min(1).values, rtol=1e-5, atol=1e-3)
    clean = every[:, names.index("clean")]
    # never helps, and hurts somewhere: by little on a paper-budget agent, which one perturbed step rarely drops
    # within the horizon (values near 99.75 differ by ~3e-4), by more than the batches' float noise (~1e-5)
    assert (value <= clean + 1e-3).all() and (value < clean - 1e-4).any()


def test_worst_of_keeps_the_critics_where_it_cannot_look_ahead() -> None:
    """Horizon 0 (the default), or an environment without a copy (Reacher), leaves the critics as the judge."""
    victim, normalizer = shipped("bdr")
    for attack, env_id in ((WorstOf(EPS), "InvertedPendulum-v5"), (WorstOf(EPS, horizon=HORIZON), "Reacher-v5")):
        attack.prepare(victim, context(env_id, normalizer))
        assert attack.lookahead is None


def test_worst_of_lookahead_is_worst_of_at_the_critics_horizon_and_refused_where_it_cannot_look_ahead() -> None:
    """The look-ahead's column plays what worst-of with horizon HORIZON plays; without a copy of the
    environment (Reacher) or with horizon 0 it is refused, never quietly the critics' worst-of."""
    victim, normalizer = shipped("vq")
    s = states(victim, normalizer, n=4)
    played = []
    for attack in (make_attack("worst-of-lookahead", EPS, seed=0, pgd_steps=5, search_iterations=2),
                   WorstOf(EPS, seed=0, pgd_steps=5, search_iterations=2, horizon=HORIZON)):
        attack.prepare(victim, context("InvertedPendulum-v5", normalizer))
        played.append(attack(victim, s))
    assert torch.equal(*played) and not torch.equal(played[0], s)
    with pytest.raises(UsageError, match="Reacher-v5 has none: use worst-of"):
        make_attack("worst-of-lookahead", EPS).prepare(victim, context("Reacher-v5", normalizer))
    with pytest.raises(UsageError, match="horizon >= 1"):
        make_attack("worst-of-lookahead", EPS, horizon=0)


@pytest.mark.slow
def test_on_the_shipped_hopper_vq_agent_the_look_ahead_judge_is_the_stronger() -> None:
    """On these 3 paired episodes of the 1e5-step agent, both judges lower the return and the look-ahead the more
    (bench/independent_search.py: clean 497, critics 219, look-ahead 96, its outside search 424)."""
    victim, normalizer = shipped("vq", "Hopper-v5")
    seeds = episode_seeds(3)
    envs = [make_env("Hopper-v5") for _ in seeds]
    returns = [run_arm(victim, None, envs, normalizer, seeds).mean]
    for name in ("worst-of", "worst-of-lookahead"):
        attack = make_attack(name, 0.075, seed=12_345)
        attack.prepare(victim, context("Hopper-v5", normalizer))
        torch.manual_seed(0)
        returns.append(run_arm(victim, attack, envs, normalizer, seeds).mean)
    clean, critics, lookahead = returns
    assert lookahead < critics < clean, returns
