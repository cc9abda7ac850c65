"""Gymnasium MuJoCo v5 environments taking the tanh policy's actions in [-1, 1]: rescaled to the real
bounds (action_range "env"), or sent as they are (action_range "unit", the official code's: its
InvertedPendulum, whose bounds are [-3, 3], only ever used a third of the force range)."""

from __future__ import annotations

import warnings

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium.wrappers import RescaleAction, TransformAction

from tirl.errors import UsageError
from tirl.presets import preset

ACTION_RANGES = ("env", "unit")


def mujoco_warning(message: str) -> None:
    """MuJoCo's warnings as Python warnings: each distinct one shows once per process, not once per model
    compiled (HalfCheetah's XML alone warned on every environment an evaluation built)."""
    warnings.warn(f"MuJoCo: {message}", RuntimeWarning, stacklevel=2)


mujoco.set_mju_user_warning(mujoco_warning)


def make_env(env_id: str, seed: int | None = None, action_range: str = "env") -> gym.Env:
    """One environment whose action space is [-1, 1]^|A| (the tanh policy's range), mapped onto the
    environment's bounds ("env") or passed through unscaled ("unit"; the bounds must contain [-1, 1])."""
    preset(env_id)
    if action_range not in ACTION_RANGES:
        raise UsageError(f"unknown --action-range {action_range!r}; valid: {', '.join(ACTION_RANGES)}")
    env = gym.make(env_id)
    space = env.action_space
    unit = gym.spaces.Box(-1.0, 1.0, space.shape, np.float32)
    if action_range == "env":
        env = RescaleAction(env, min_action=unit.low, max_action=unit.high)
    elif np.all(space.low <= -1) and np.all(space.high >= 1):
        env = TransformAction(env, lambda a: a, unit)
    else:
        env.close()
        raise UsageError(f"--action-range unit needs bounds that contain [-1, 1]; {env_id}'s are "
                         f"[{space.low.min():g}, {space.high.max():g}]; use --action-range env")
    if seed is not None:
        env.action_space.seed(seed)
    return env


def spaces(env_id: str) -> tuple[int, int]:
    """(observation dim, action dim) of env_id."""
    env = make_env(env_id)
    try:
        return int(np.prod(env.observation_space.shape)), int(np.prod(env.action_space.shape))
    finally:
        env.close()
