"""The threat model as a Gymnasium wrapper: every observation an agent sees is attacked first.

For users who only want tirl's attacks, with any policy (SB3, CleanRL, hand-written):

    from tirl.attacks import Victim
    from tirl.attacks.pgd import MinQ
    from tirl.attacks.wrapper import AttackedObservation
    from tirl.envs import make_env
    from tirl.integrations.sb3_import import load_sb3
    agent, normalizer, _ = load_sb3("model.zip", "InvertedPendulum-v5", "vecnormalize.pkl")
    victim = Victim(agent.actor, agent.critic, agent.transform, threat="white")
    env = AttackedObservation(make_env("InvertedPendulum-v5"), MinQ(0.3), victim, normalizer)

At each reset and step the raw observation o is standardized (s = normalizer(o)), the attack picks
s~ with ||s~ - s||_inf <= eps (checked, in standardized units, as everywhere in tirl), and the policy
gets normalizer.unnormalize(s~): a raw observation, for policies that standardize it themselves
(SB3 with VecNormalize holding the same statistics). With standardized=True it gets s~ itself.
The clean observation is in info["clean_observation"]. The attack sees the victim (the networks
it differentiates), which is usually, but need not be, the policy being run.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import torch

from tirl.attacks.base import Attack, Victim, check_budget
from tirl.normalizer import Normalizer


class AttackedObservation(gym.Wrapper):
    """Applies `attack` (against `victim`, in `normalizer`'s standardized space) to each observation."""

    def __init__(self, env: gym.Env, attack: Attack, victim: Victim, normalizer: Normalizer,
                 standardized: bool = False):
        super().__init__(env)
        self.attack, self.victim, self.normalizer, self.standardized = attack, victim, normalizer, standardized
        if standardized:
            shape = env.observation_space.shape
            self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape, np.float32)

    def perturb(self, obs: np.ndarray) -> np.ndarray:
        """The attacked observation for a raw one (standardized if so constructed)."""
        s = torch.as_tensor(self.normalizer(np.asarray(obs)[None]), device=self.victim.device)
        s_adv = self.attack(self.victim, s)
        check_budget(s, s_adv, self.attack.eps)
        z = s_adv[0].cpu().numpy()
        return z if self.standardized else self.normalizer.unnormalize(z).astype(obs.dtype)

    def reset(self, **kwargs) -> tuple[np.ndarray, dict[str, Any]]:
        obs, info = self.env.reset(**kwargs)
        self.attack.reset(1)
        return self.perturb(obs), {**info, "clean_observation": obs}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        return self.perturb(obs), reward, terminated, truncated, {**info, "clean_observation": obs}
