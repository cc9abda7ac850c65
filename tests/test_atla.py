"""PA-ATLA: the agent sees and stores the adversary's states, refresh schedule, resume, names, CLI, grid hashes."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

from conftest import PENDULUM
from tirl import train as training
from tirl.cli import main
from tirl.experiments.grid import config_digest, digest
from tirl.run import TrainConfig, method_name

EPS = 0.3
SMALL = dict(steps=320, warmup_steps=200, eval_every=100_000, eval_episodes=1, checkpoint_every=320,
             atla_steps=256, atla_every=60, replay_size=1000)


class CleanRecorder(gym.Wrapper):
    """Keeps every clean observation the environment hands out, in order."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.seen: list[np.ndarray] = []

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self.seen.append(obs)
        return obs, info

    def step(self, action):
        out = self.env.step(action)
        self.seen.append(out[0])
        return out


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> tuple[training.Trainer, list[np.ndarray]]:
    """A 320-step PA-ATLA run (directors trained at steps 200 and 260) and its clean observations."""
    torch.set_num_threads(1)
    config = TrainConfig(env_id=PENDULUM, seed=3, **SMALL)
    trainer = training.start(config, tmp_path_factory.mktemp("atla") / "run", progress=False)
    recorder = CleanRecorder(trainer.env)
    trainer.env = recorder
    trainer.train()
    return trainer, recorder.seen


def test_stored_states_are_clean_in_warmup_and_attacked_within_eps_after(trained) -> None:
    trainer, _ = trained
    assert trainer.adversary.refreshes == 3  # steps 200, 260 and 320
    stored = trainer.normalizer(trainer.replay.obs[:trainer.replay.size])
    clean = trainer.normalizer(np.stack(recorded_obs(trained)))
    gap = np.abs(stored - clean).max(-1)
    assert np.all(gap[:201] < 1e-5)  # warm-up, and the state seen as the first director was trained
    assert np.all(gap[201:] <= EPS + 1e-4)  # the budget, in standardized units
    assert np.mean(gap[201:] > 0.5 * EPS) > 0.9  # PGD pushes to the edge of the ball


def recorded_obs(trained) -> list[np.ndarray]:
    """The clean observation behind each stored transition (the one the agent acted on)."""
    trainer, seen = trained
    out, i = [], 0
    for k in range(trainer.replay.size):
        out.append(seen[i])
        i += 2 if trainer.replay.terminated[k] else 1  # after a terminal state comes the reset observation
    return out


def test_the_adversary_moves_the_agents_actions(trained) -> None:
    """A sanity check that the director drives a working PA-AD attack, not an inert wrapper."""
    trainer, _ = trained
    adversary = trainer.adversary
    s = torch.as_tensor(trainer.normalizer(trainer.replay.obs[:64]))
    from tirl.agent.atla import victim

    s_adv = adversary.attack(victim(trainer.agent), s)
    assert (s_adv - s).abs().max() <= EPS + 1e-6
    with torch.no_grad():
        moved = (trainer.agent.act(s_adv[None], True) - trainer.agent.act(s[None], True)).abs().mean()
    assert moved > 0


def test_resume_restores_the_director(trained) -> None:
    trainer, _ = trained
    again = training.resume(trainer.run.path, progress=False)
    assert again.adversary.refreshes == trainer.adversary.refreshes
    saved, loaded = trainer.adversary.attack.director.state_dict(), again.adversary.attack.director.state_dict()
    assert saved.keys() == loaded.keys() and all(torch.equal(saved[k], loaded[k]) for k in saved)


def test_schedule_defaults_and_method_names() -> None:
    config = TrainConfig(env_id=PENDULUM, steps=21_000, warmup_steps=1000, atla_steps=5000).resolved()
    assert (config.atla_eps, config.atla_every) == (EPS, 5000)
    adversary = training.adversary(config)
    assert [s for s in range(0, 21_001, 500) if adversary.due(s)] == [1000, 6000, 11000, 16000, 21000]
    assert training.adversary(TrainConfig(env_id=PENDULUM).resolved()) is None
    assert method_name(config, None) == "SAC-PA-ATLA"
    assert method_name(dataclasses.replace(config, defense="vq"), None) == "SAC-TIRL-VQ+PA-ATLA"


ADDED_LATER = ("atla_steps", "atla_eps", "atla_every", "precision", "action_range")  # after the first runs


def test_grid_hash_of_runs_without_the_later_features_is_unchanged() -> None:
    plain = TrainConfig(env_id=PENDULUM).resolved().to_json()
    old = {k: v for k, v in plain.items() if k not in ADDED_LATER}  # as hashed before any of them existed
    assert config_digest(plain) == digest(old)
    for key, on in (("atla_steps", 100), ("precision", "bf16"), ("action_range", "unit")):
        assert config_digest({**plain, key: on}) != digest(old)


@pytest.mark.parametrize("flags, message", [
    (["--pa-atla", "--atla-steps", "0"], "--atla-steps must be >= 1 with --pa-atla"),
    (["--atla-eps", "0.1"], "--atla-eps and --atla-every need --pa-atla"),
    (["--pa-atla", "--atla-eps", "-1"], "--atla-eps must be a finite number >= 0"),
    (["--pa-atla", "--atla-every", "0"], "--atla-every must be >= 1"),
])
def test_cli_rejects_bad_pa_atla_settings(tmp_path: Path, capsys, flags: list[str], message: str) -> None:
    assert main(["train", "--env", PENDULUM, *flags, "--out", str(tmp_path / "run"), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"tirl: error: {message}") and err.count("\n") == 1
    assert not (tmp_path / "run").exists()
