"""PA-AD (Sun et al. 2022, "Who is the strongest enemy?"): a learned director steering a gradient actor.

The director is a PPO policy (Stable-Baselines3) that sees the clean standardized state and outputs a
direction d in the victim's action space, [-1, 1]^|A| (256-256 ReLU, tanh output: SB3 squashes only
with gSDE exploration, so the director uses gSDE). The actor turns d into a state in the eps-ball by
PGD (the usual options steps/step_size/random_start/restarts/keep_best/sign) maximizing
cos(delta, d) + ||delta||_2 with delta = mu(s~) - mu(s), the change of the victim's pre-squash mean:
gradient ascent on the paper's objective (the released code's single FGSM step descends it, a sign
slip) and 10 PGD steps instead of one. The director's reward is minus the victim's raw reward;
episodes end when the victim's do. It trains against the deterministic victim tanh(mu(.)) the
evaluator attacks, with mu through T in white-box and without T in gray-box (the paper's gray-box
PA-AD "excludes the transformation from the pre-trained policy"), and its actor's gradients follow
the same threat model.

Trained once per (victim checkpoint, eps, threat, hyperparameters), cached in context.cache_dir as
the director policy's state_dict (weights-only); inference rebuilds an identical SB3 policy.
Default budget: `director_steps` = 100,000 environment steps times context.budget (the reference
runs 2M; the PPO settings are SB3's, which match the reference's 2048 x 10 epochs x 64, with the
learning rate annealed linearly to 0 as in the reference). Measured cost on InvertedPendulum-v5 on 2
shared CPU cores: see the README of the attack benchmarks or this module's tests.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from tirl.attacks.base import Attack, AttackContext, Victim
from tirl.attacks.pgd import PGDConfig, pgd_maximize
from tirl.attacks.rollout import cache_file, pgd_settings, seeded, victim_digest
from tirl.checkpoint import load_torch, save_torch
from tirl.envs import make_env
from tirl.errors import UsageError
from tirl.normalizer import Normalizer

TRAIN_SEED = 40_000_000  # director training episodes: disjoint from evaluation's 12345 + i


@dataclass(frozen=True)
class DirectorConfig:
    """PPO settings of the director; director_steps is multiplied by the context budget."""

    director_steps: int = 100_000
    n_envs: int = 1
    n_steps: int = 2048
    batch_size: int = 64
    n_epochs: int = 10
    lr: float = 3e-4
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    ent_coef: float = 0.0
    log_std_init: float = -2.0
    sde_sample_freq: int = 4
    hidden: tuple[int, ...] = (256, 256)

    def __post_init__(self) -> None:
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        if min(self.director_steps, self.n_envs, self.n_steps, self.batch_size, self.n_epochs) < 1:
            raise UsageError("pa-ad director_steps, n_envs, n_steps, batch_size and n_epochs must be >= 1")

    def policy_kwargs(self) -> dict[str, Any]:
        """SB3 policy arguments: 256-256 ReLU actor and critic, tanh-squashed gSDE actions."""
        return {"net_arch": {"pi": list(self.hidden), "vf": list(self.hidden)}, "activation_fn": nn.ReLU,
                "log_std_init": self.log_std_init, "squash_output": True}


def steer(victim: Victim, s: torch.Tensor, d: torch.Tensor, eps: float, pgd: PGDConfig,
          generator: torch.Generator | None = None) -> torch.Tensor:
    """The actor: the state in the eps-ball that moves the victim's pre-squash mean furthest along d."""
    with torch.no_grad():
        mu = victim.mean(s)[0]
    d_norm = d.norm(dim=-1).clamp_min(1e-8)

    def alignment(x: torch.Tensor) -> torch.Tensor:
        delta = victim.mean(x)[0] - mu
        size = delta.square().sum(-1).add(1e-12).sqrt()
        return (delta * d).sum(-1) / (size * d_norm) + size

    return pgd_maximize(alignment, s, eps, pgd, generator)


class DirectorEnv(gym.Env):
    """The director's MDP: observe the clean standardized state, choose a direction, get -r."""

    def __init__(self, env_id: str, victim: Victim, normalizer: Normalizer, eps: float, pgd: PGDConfig):
        self.env, self.victim, self.normalizer, self.eps, self.pgd = make_env(env_id), victim, normalizer, eps, pgd
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (normalizer.dim,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (victim.actor.act_dim,), np.float32)
        self.s = np.zeros(normalizer.dim, np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        obs, info = self.env.reset(seed=seed)
        self.s = self.normalizer(obs)
        return self.s, info

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        s = torch.as_tensor(self.s)[None]
        s_adv = steer(self.victim, s, torch.as_tensor(action, dtype=torch.float32)[None], self.eps, self.pgd)
        with torch.no_grad():
            a = torch.tanh(self.victim.mean(s_adv)[0])[0]
        obs, r, terminated, truncated, info = self.env.step(a.numpy())
        self.s = self.normalizer(obs)
        return self.s, -float(r), bool(terminated), bool(truncated), info

    def close(self) -> None:
        self.env.close()


def director_policy(obs_dim: int, act_dim: int, config: DirectorConfig) -> nn.Module:
    """An SB3 policy identical to the trained director's, for weights-only loading."""
    from stable_baselines3.common.policies import ActorCriticPolicy

    obs_space = gym.spaces.Box(-np.inf, np.inf, (obs_dim,), np.float32)
    act_space = gym.spaces.Box(-1.0, 1.0, (act_dim,), np.float32)
    return ActorCriticPolicy(obs_space, act_space, lambda _: 0.0, use_sde=True, **config.policy_kwargs())


def train_director(victim: Victim, context: AttackContext, eps: float, pgd: PGDConfig,
                   config: DirectorConfig, steps: int) -> dict[str, torch.Tensor]:
    """PPO on the director's MDP; returns the policy's state_dict."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv

    env = DummyVecEnv([lambda: DirectorEnv(context.env_id, victim, context.normalizer, eps, pgd)] * config.n_envs)
    env.seed(TRAIN_SEED + 1000 * context.seed)
    model = PPO("MlpPolicy", env, learning_rate=lambda progress: config.lr * progress, n_steps=config.n_steps,
                batch_size=config.batch_size, n_epochs=config.n_epochs, gamma=config.gamma,
                gae_lambda=config.gae_lambda, clip_range=config.clip_range, ent_coef=config.ent_coef,
                use_sde=True, sde_sample_freq=config.sde_sample_freq, policy_kwargs=config.policy_kwargs(),
                seed=context.seed, device="cpu", verbose=0)
    model.learn(total_timesteps=steps)
    env.close()
    return {k: v.detach().clone() for k, v in model.policy.state_dict().items()}


class PAAD(Attack):
    """PA-AD: a PPO director picks the action-space direction, a PGD actor realises it in the eps-ball."""

    name = "pa-ad"

    def __init__(self, eps: float, *, steps: int = 10, step_size: float | None = None, random_start: bool = True,
                 restarts: int = 0, keep_best: bool = False, seed: int | None = None,
                 director_steps: int = DirectorConfig.director_steps, n_envs: int = DirectorConfig.n_envs,
                 lr: float = DirectorConfig.lr, n_steps: int = DirectorConfig.n_steps,
                 clip_range: float = DirectorConfig.clip_range, ent_coef: float = DirectorConfig.ent_coef):
        super().__init__(eps)
        self.pgd = pgd_settings(steps, step_size, random_start, restarts, keep_best)
        self.generator = seeded(seed)
        self.config = DirectorConfig(director_steps=int(director_steps), n_envs=int(n_envs), lr=float(lr),
                                     n_steps=int(n_steps), clip_range=float(clip_range), ent_coef=float(ent_coef))
        self.director: nn.Module | None = None

    def prepare(self, victim: Victim, context: AttackContext) -> None:
        """Train the director for this victim, eps and threat model, or load it from the cache."""
        steps = max(1, round(self.config.director_steps * context.budget))
        key = {"victim": victim_digest(victim, context.normalizer), "env": context.env_id, "seed": context.seed,
               "eps": self.eps, "threat": victim.threat, "steps": steps, "pgd": dataclasses.asdict(self.pgd),
               "config": dataclasses.asdict(self.config)}
        path = cache_file(context, "pa-ad", key)
        if path is not None and path.exists():
            state = load_torch(path)["policy"]
        else:
            state = train_director(victim, context, self.eps, self.pgd, self.config, steps)
            if path is not None:
                save_torch(path, {"policy": state})
        director = director_policy(context.normalizer.dim, victim.actor.act_dim, self.config)
        director.load_state_dict(state)
        self.director = director.eval().requires_grad_(False)

    def direction(self, s: torch.Tensor) -> torch.Tensor:
        """The director's deterministic direction tanh(mean) for states s (B, D)."""
        if self.director is None:
            raise UsageError("pa-ad needs prepare(victim, context) before it can attack")
        with torch.no_grad():
            return self.director.get_distribution(s).mode()

    def perturb(self, victim: Victim, s: torch.Tensor) -> torch.Tensor:
        return steer(victim, s, self.direction(s), self.eps, self.pgd, self.generator)
