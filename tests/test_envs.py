"""The environments' action ranges: the policy's [-1, 1] rescaled to the bounds, or sent unscaled."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.wrappers import RescaleAction

from conftest import PENDULUM, untrained_run
from tirl import envs
from tirl.attacks import AttackContext
from tirl.envs import make_env
from tirl.errors import UsageError
from tirl.evaluation import Subject, load_run
from tirl.normalizer import Normalizer
from tirl.run import TrainConfig
from tirl.train import start


def force(env: gym.Env, action: float) -> np.ndarray:
    """The actuator control MuJoCo receives when the policy outputs `action` in every dimension."""
    env.reset(seed=0)
    env.step(np.full(env.action_space.shape, action, np.float32))
    return env.unwrapped.data.ctrl.copy()


@pytest.mark.parametrize("env_id, action_range, expected", [
    (PENDULUM, "env", 3.0),   # InvertedPendulum's bounds are [-3, 3]
    (PENDULUM, "unit", 1.0),  # the official code's: a third of the force range
    ("Hopper-v5", "env", 1.0),
    ("Hopper-v5", "unit", 1.0),  # bounds [-1, 1]: the two ranges are one
])
def test_the_policys_unit_action_reaches_the_actuator_scaled_as_asked(env_id, action_range, expected):
    env = make_env(env_id, action_range=action_range)
    assert np.all(env.action_space.low == -1) and np.all(env.action_space.high == 1)
    assert np.allclose(force(env, 1.0), expected) and np.allclose(force(env, -0.5), -0.5 * expected)


def test_unit_actions_need_bounds_that_contain_them(monkeypatch):
    real = gym.make
    half = np.full(1, 0.5, np.float32)
    narrow = lambda env_id: RescaleAction(real(env_id), min_action=-half, max_action=half)  # noqa: E731
    monkeypatch.setattr(envs.gym, "make", narrow)
    with pytest.raises(UsageError, match=r"needs bounds that contain \[-1, 1\]; .* are \[-0.5, 0.5\]"):
        make_env(PENDULUM, action_range="unit")
    with pytest.raises(UsageError, match="unknown --action-range 'full'; valid: env, unit"):
        make_env(PENDULUM, action_range="full")


def test_a_unit_range_run_trains_evaluates_and_is_attacked_in_unit_range(tmp_path: Path):
    config = TrainConfig(env_id=PENDULUM, steps=200, warmup_steps=100, eval_every=10**9, checkpoint_every=100,
                         eval_episodes=1, action_range="unit")
    trainer = start(config, tmp_path / "run", progress=False)
    assert np.allclose(force(trainer.env, 1.0), 1.0)
    trainer.train()
    with Subject.open(tmp_path / "run", load_run(tmp_path / "run", None), episodes=2, seed=0) as subject:
        assert subject.action_range == "unit" and np.allclose(force(subject.envs[0], 1.0), 1.0)
    context = AttackContext(PENDULUM, Normalizer(4), cache_dir=None, action_range=subject.action_range)
    assert np.allclose(force(context.make_env(), 1.0), 1.0)
    default = untrained_run(tmp_path / "default")
    with Subject.open(default, load_run(default, None), episodes=1, seed=0) as subject:
        assert subject.action_range == "env" and np.allclose(force(subject.envs[0], 1.0), 3.0)
