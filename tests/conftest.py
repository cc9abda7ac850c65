"""Shared fixtures: small trained InvertedPendulum-v5 agents, trained once per test session.

Set TIRL_TEST_CACHE=DIR to keep them between sessions while developing (CI trains them afresh).
Under pytest-xdist (`make test` runs two workers) the workers share one directory of them: worker i
trains PREWARM[i::n] first, side by side, and a file lock per agent makes any other worker that needs
one wait for it. The longest test files run first (LONGEST_FIRST), so the workers finish together.
"""

from __future__ import annotations

import json
import math
import os
import shutil
from pathlib import Path
from typing import Callable

import numpy as np
import pytest
import torch
from filelock import FileLock

from tirl.attacks import AttackContext, Victim, make_attack
from tirl.checkpoint import read_json
from tirl.envs import make_env
from tirl.run import RunDir, TrainConfig, agent_state, build_agent, load_agent
from tirl.train import resume, start
from tirl.transforms import BDR

PENDULUM = "InvertedPendulum-v5"
# The learning bar every shared trained agent must clear: mean deterministic return over 10 evaluation
# episodes (+1 per step balanced, capped at 1000 steps), i.e. it balances nearly every episode to the cap;
# an untrained network drops the pole within a few steps (return < 50; tests/test_shipped_agents.py).
LEARNED = 950.0
PREWARM = ("vq", "none", "bdr")  # the shared agents, the slowest to train first
# test files by their time in `make test` (--durations on the standard machine), the longest first
LONGEST_FIRST = ("test_adaptive.py", "test_reliability.py", "test_grid.py", "test_install.py", "test_attacks.py",
                 "test_train.py", "test_worst_of.py", "test_seeds.py", "test_atla.py")


def pendulum_config(defense: str, seed: int = 0) -> TrainConfig:
    """The fast learning-test setting: stops once a 10-episode evaluation reaches LEARNED."""
    return TrainConfig(env_id=PENDULUM, defense=defense, steps=30_000, seed=seed, warmup_steps=1_000,
                       codebook_size=2_000, eval_every=2_500, checkpoint_every=2_500, eval_episodes=10)


def pytest_configure(config: pytest.Config) -> None:
    """Each xdist worker gets one torch thread, so two workers on two cores do not oversubscribe them."""
    if os.environ.get("PYTEST_XDIST_WORKER"):
        torch.set_num_threads(1)


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """The LONGEST_FIRST files' tests first, in that order, the rest as collected (xdist deals them in order)."""
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))


@pytest.fixture(scope="session", autouse=True)
def prewarm(request: pytest.FixtureRequest) -> None:
    """Under xdist, where any collected test needs a shared agent, worker i trains PREWARM[i::n] before its
    first test, so the workers train the agents at once instead of one waiting on the other's lock."""
    count = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
    if count < 2 or not any("trained_pendulum" in item.fixturenames for item in request.session.items):
        return
    trained = request.getfixturevalue("trained_pendulum")
    for defense in PREWARM[int(os.environ["PYTEST_XDIST_WORKER"].removeprefix("gw"))::count]:
        trained(defense)


@pytest.fixture(scope="session")
def trained_pendulum(tmp_path_factory) -> Callable[[str], Path]:
    """trained_pendulum(defense) -> run directory of an agent trained until it balances."""
    session_dir = tmp_path_factory.getbasetemp()
    shared = session_dir.parent if os.environ.get("PYTEST_XDIST_WORKER") else session_dir  # workers' common parent
    root = Path(os.environ.get("TIRL_TEST_CACHE") or shared / "trained")
    root.mkdir(parents=True, exist_ok=True)
    done: dict[str, Path] = {}

    def get(defense: str = "none") -> Path:
        if defense in done:
            return done[defense]
        path = root / f"ip-{defense}"
        with FileLock(f"{path}.lock"):
            if not RunDir(path).exists():
                start(pendulum_config(defense), path, progress=False).train(stop_at_return=LEARNED)
            else:
                trainer = resume(path, progress=False)
                if trainer.best_eval < LEARNED and trainer.step < trainer.config.steps:
                    trainer.train(stop_at_return=LEARNED)
        score = checkpoint_return(path)
        assert score >= LEARNED, (f"the {defense} pendulum fixture never learned: its checkpointed agent scores "
                                  f"{score:.1f} < {LEARNED}; tests on it would test an untrained agent")
        done[defense] = path
        return path

    return get


def own_states(run: Path, n: int = 120):
    """A trained run's agent and n standardized states from its own deterministic episodes (seed 12345 on)."""
    agent, normalizer, config = load_agent(run)
    agent.requires_grad_(False)
    env, out, player = make_env(config.env_id), [], Victim(agent.actor, agent.critic, agent.transform)
    obs, _ = env.reset(seed=12345)
    while len(out) < n:
        s = torch.as_tensor(normalizer(obs[None]))
        out.append(s[0])
        obs, _, terminated, truncated, _ = env.step(player.act(s)[0].numpy())
        if terminated or truncated:
            obs, _ = env.reset()
    env.close()
    return agent, torch.stack(out)


def checkpoint_return(run: Path) -> float:
    """The mean return of the evaluation at the run's checkpoint step: the score of the agent tests load."""
    step = read_json(run / "checkpoints" / "latest.json")["step"]
    evals = [json.loads(line) for line in (run / "evals.jsonl").read_text().splitlines()]
    return next((e["mean"] for e in reversed(evals) if e["step"] == step), -math.inf)


@pytest.fixture(scope="module")
def one_thread():
    """Small-batch PGD, critic and PPO updates run fastest on one torch thread (module scope, so
    module-scoped attacker-training fixtures that request it run under it too)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def pendulum(trained_pendulum, tmp_path_factory) -> tuple[Victim, AttackContext]:
    """(gray-box victim, attack context) for the trained undefended pendulum; attackers cached afresh."""
    agent, normalizer, config = load_agent(trained_pendulum("none"))
    victim = Victim(agent.actor, agent.critic, agent.transform, "gray")
    return victim, AttackContext(config.env_id, normalizer, cache_dir=tmp_path_factory.mktemp("attackers"))


def untrained_run(path: Path, defense: str = "none", seed: int = 0, normalizer: bool = True) -> Path:
    """A run directory holding a freshly initialised pendulum agent (fast stand-in for a trained one)."""
    config = TrainConfig(env_id=PENDULUM, defense=defense, bin_width=0.5, codebook_size=16, seed=seed).resolved()
    torch.manual_seed(seed)
    agent, norm = build_agent(config)
    run = RunDir(path)
    run.path.mkdir(parents=True)
    run.write_config(config)
    state = agent_state(agent, norm)
    if not normalizer:
        del state["normalizer"]
    run.save_checkpoint(1, state, None)
    return path


def copy_run(src: Path, dst: Path) -> Path:
    """A copy without logs or earlier evaluations, so evaluations never write into the shared fixture."""
    shutil.copytree(src, dst, ignore=shutil.ignore_patterns("tb", "evals", "attackers", "denoisers"))
    return dst


def assert_learned_attack_budget(attack, victim: Victim, threat: str, dim: int, name: str, eps: float) -> None:
    """A trained attack's raw perturbation (before the base class's check) spends most of the eps ball and never
    more, on victim's networks behind a BDR under threat; at eps 0 it returns s."""
    v = Victim(victim.actor, victim.critic, BDR(0.05), threat)
    s = 3 * torch.randn(64, dim, generator=torch.Generator().manual_seed(1))
    raw = attack.perturb(v, s)
    assert float((raw - s).abs().max()) <= eps + 1e-5
    assert float((raw - s).abs().max()) > 0.5 * eps
    assert torch.equal(make_attack(name, 0.0)(v, s), s)


def same_state(a, b, where: str = "state") -> None:
    """Assert two nested training states (dicts, lists, tensors, arrays, numbers) are bitwise equal."""
    assert type(a) is type(b), where
    if isinstance(a, dict):
        assert a.keys() == b.keys(), where
        for k in a:
            same_state(a[k], b[k], f"{where}[{k!r}]")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            same_state(x, y, f"{where}[{i}]")
    elif isinstance(a, torch.Tensor):
        assert a.dtype == b.dtype and torch.equal(a, b), where
    elif isinstance(a, np.ndarray):
        assert np.array_equal(a, b), where
    else:
        assert a == b, where


@pytest.fixture
def weights_only_flags(monkeypatch) -> list:
    """The weights_only argument of every torch.load call during the test (a cache must load weights-only)."""
    real_load, flags = torch.load, []

    def spy(*args, **kwargs):
        flags.append(kwargs.get("weights_only"))
        return real_load(*args, **kwargs)

    monkeypatch.setattr(torch, "load", spy)
    return flags
