"""Gymnasium MuJoCo v5 environments with actions rescaled from [-1, 1] to the real bounds."""

from __future__ import annotations

import warnings

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium.wrappers import RescaleAction

from tirl.presets import preset


def mujoco_warning(message: str) -> None:
    """MuJoCo's warnings as Python warnings: each distinct one shows once per process, not once per model
    compiled (HalfCheetah's XML alone warned on every environment an evaluation built)."""
    warnings.warn(f"MuJoCo: {message}", RuntimeWarning, stacklevel=2)


mujoco.set_mju_user_warning(mujoco_warning)


def make_env(env_id: str, seed: int | None = None) -> gym.Env:
    """One environment whose action space is [-1, 1]^|A| (the tanh policy's range)."""
    preset(env_id)
    env = gym.make(env_id)
    shape = env.action_space.shape
    env = RescaleAction(env, min_action=-np.ones(shape, np.float32), max_action=np.ones(shape, np.float32))
    if seed is not None:
        env.action_space.seed(seed)
    return env


def make_vector_env(env_id: str, n: int) -> gym.vector.VectorEnv:
    """n environments stepped in lockstep (same-step autoreset), for batched evaluation."""
    preset(env_id)
    return gym.vector.SyncVectorEnv(
        [lambda: make_env(env_id) for _ in range(n)],
        autoreset_mode=gym.vector.AutoresetMode.SAME_STEP,
    )


def spaces(env_id: str) -> tuple[int, int]:
    """(observation dim, action dim) of env_id."""
    env = make_env(env_id)
    try:
        return int(np.prod(env.observation_space.shape)), int(np.prod(env.action_space.shape))
    finally:
        env.close()
