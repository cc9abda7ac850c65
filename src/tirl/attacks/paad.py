"""PA-AD (Sun et al. 2022, "Who is the strongest enemy?"): a learned director steering a gradient actor.

Director: a PPO policy (Stable-Baselines3) that sees the clean standardized state and outputs a
direction d in the victim's action space, [-1, 1]^|A| (256-256 ReLU, tanh output; SB3 squashes only
with gSDE exploration, so the director explores with gSDE). Its reward is minus the victim's reward,
its episodes end when the victim's do. Like the reference it standardizes its own observations and
rewards with running statistics (SB3 VecNormalize; the reference's director sees the victim's running
z-scores, which are tight around the victim's trajectories, and normalized rewards), and it trains
against the stochastic victim tanh(mu + sigma n) while the evaluation attacks the deterministic one.
Actor: PGD in the eps-ball (the usual options steps/step_size/random_start/restarts/keep_best)
maximizing cos(delta, d) + ||delta||_2, delta = mu(s~) - mu(s), the change of the victim's pre-squash
mean: ascent on the paper's objective (the released code's single FGSM step descends it) with 10
steps instead of one. Threat model: in gray-box the director trains against the policy without T
and its actor's gradients bypass T ("the transformation is excluded from the pre-trained policy");
in white-box both go through T. The n training environments run in lockstep so that one batched
PGD call serves them all (SB3 VecEnv), about n times cheaper than one PGD per environment.

Trained once per (victim checkpoint, eps, threat, settings) and cached in context.cache_dir as the
director's state_dict (policy weights and observation statistics; weights-only load, no pickles).
PA-ATLA retrains it during training without the cache (PAAD.learn), each time continuing the previous
PPO learner (policy, Adam state, VecNormalize statistics) when given one.
Default budget: director_steps = 100,000 environment steps x context.budget (the reference runs 2M),
8 environments x 256 steps per rollout (the reference's 2048), 10 epochs of minibatch 64, learning
rate 3e-4 annealed linearly to 0, clip 0.2, no entropy bonus. Measured on InvertedPendulum-v5 with
2 shared CPU cores: 100k steps in about 3 minutes (about 550 steps/s). While a director trains, a
tqdm bar on stderr counts its steps when stderr is a terminal (TQDM_DISABLE=1: never).
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import os
import random
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.running_mean_std import RunningMeanStd
from stable_baselines3.common.vec_env import VecEnv, VecNormalize
from torch import nn
from tqdm import tqdm

from tirl.attacks.base import Attack, AttackContext, Victim
from tirl.attacks.pgd import PGDConfig, pgd_maximize
from tirl.attacks.rollout import cache_file, pgd_settings, seeded, victim_digest
from tirl.checkpoint import load_torch, save_torch
from tirl.errors import UsageError

TRAIN_SEED = 40_000_000  # director training episodes: disjoint from evaluation's 12345 + i
OBS_CLIP, OBS_EPS = 10.0, 1e-8  # the director's own observation standardization (SB3 VecNormalize defaults)


@dataclass(frozen=True)
class DirectorConfig:
    """PPO settings of the director; director_steps is multiplied by the context budget.

    stochastic_victim: train against tanh(mu + sigma n), as the reference does (its PPO victim samples
    during adversary training); a robust deterministic victim rarely fails under random directions,
    which leaves the director no signal to learn from, while the noisy one fails often enough.
    """

    director_steps: int = 100_000
    n_envs: int = 8
    n_steps: int = 256  # per environment: 8 x 256 = the reference's 2048-step rollout
    batch_size: int = 64
    n_epochs: int = 10
    lr: float = 3e-4
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    ent_coef: float = 0.0
    log_std_init: float = 0.0
    sde_sample_freq: int = -1  # one exploration matrix per rollout: temporally coherent, state-dependent noise
    hidden: tuple[int, ...] = (256, 256)
    stochastic_victim: bool = True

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


class DirectorVecEnv(VecEnv):
    """n copies of the director's MDP in lockstep, sharing one batched actor (PGD) call per step.

    Observation: the clean standardized state; action: a direction in [-1, 1]^|A|; reward: minus the
    victim's reward; episodes end when the victim's do (SB3 conventions: auto-reset, with the final
    state in info["terminal_observation"] and time-limit ends marked for bootstrapping).
    """

    def __init__(self, context: AttackContext, victim: Victim, eps: float, pgd: PGDConfig, n: int,
                 stochastic: bool = False):
        self.envs = [context.make_env() for _ in range(n)]
        normalizer = context.normalizer
        self.victim, self.normalizer, self.eps, self.pgd, self.stochastic = victim, normalizer, eps, pgd, stochastic
        super().__init__(n, gym.spaces.Box(-np.inf, np.inf, (normalizer.dim,), np.float32),
                         gym.spaces.Box(-1.0, 1.0, (victim.actor.act_dim,), np.float32))
        self.s = np.zeros((n, normalizer.dim), np.float32)
        self.directions = np.zeros((n, victim.actor.act_dim), np.float32)

    def reset(self) -> np.ndarray:
        self.s = np.stack([self.normalizer(env.reset(seed=seed)[0]) for env, seed in zip(self.envs, self._seeds)])
        self._reset_seeds()
        return self.s.copy()

    def step_async(self, actions: np.ndarray) -> None:
        self.directions = np.asarray(actions, np.float32)

    def step_wait(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict]]:
        device = self.victim.device
        s, d = (torch.as_tensor(x, device=device) for x in (self.s, self.directions))
        s_adv = steer(self.victim, s, d, self.eps, self.pgd)
        with torch.no_grad():
            mean, log_std = self.victim.mean(s_adv)
            noise = log_std.exp() * torch.randn(mean.shape).to(device) if self.stochastic else 0.0
            actions = torch.tanh(mean + noise).cpu().numpy()
        rewards, dones, infos = np.zeros(self.num_envs, np.float32), np.zeros(self.num_envs, bool), []
        for i, env in enumerate(self.envs):
            obs, r, terminated, truncated, info = env.step(actions[i])
            rewards[i], dones[i], info = -float(r), terminated or truncated, dict(info)
            self.s[i] = self.normalizer(obs)
            if dones[i]:
                info["terminal_observation"] = self.s[i].copy()
                info["TimeLimit.truncated"] = truncated and not terminated
                self.s[i] = self.normalizer(env.reset()[0])
            infos.append(info)
        return self.s.copy(), rewards, dones, infos

    def close(self) -> None:
        for env in self.envs:
            env.close()

    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        return [getattr(self.envs[i], attr_name) for i in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        for i in self._get_indices(indices):
            setattr(self.envs[i], attr_name, value)

    def env_method(self, method_name: str, *args: Any, indices: Any = None, **kwargs: Any) -> list[Any]:
        return [getattr(self.envs[i], method_name)(*args, **kwargs) for i in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class: type, indices: Any = None) -> list[bool]:
        return [isinstance(self.envs[i], wrapper_class) for i in self._get_indices(indices)]


class Director(nn.Module):
    """The trained director: its own running standardization of s, then the SB3 policy's tanh(mean)."""

    def __init__(self, obs_dim: int, act_dim: int, config: DirectorConfig):
        super().__init__()
        obs_space = gym.spaces.Box(-np.inf, np.inf, (obs_dim,), np.float32)
        act_space = gym.spaces.Box(-1.0, 1.0, (act_dim,), np.float32)
        self.policy = ActorCriticPolicy(obs_space, act_space, lambda _: 0.0, use_sde=True, **config.policy_kwargs())
        self.register_buffer("obs_mean", torch.zeros(obs_dim))
        self.register_buffer("obs_var", torch.ones(obs_dim))

    @torch.no_grad()
    def forward(self, s: torch.Tensor) -> torch.Tensor:
        """Deterministic directions (B, |A|) for standardized states s (B, D)."""
        x = ((s - self.obs_mean) / (self.obs_var + OBS_EPS).sqrt()).clamp(-OBS_CLIP, OBS_CLIP)
        return self.policy.get_distribution(x).mode()


class DirectorProgress(BaseCallback):
    """A tqdm bar of the director's training steps on stderr: shown on a terminal only, or never with
    TQDM_DISABLE=1 (tqdm's own switch)."""

    def __init__(self, total: int, desc: str):
        super().__init__()
        self.bar = tqdm(total=total, desc=desc, unit="step", dynamic_ncols=True, leave=False,
                        disable=True if os.environ.get("TQDM_DISABLE") else None)

    def _on_step(self) -> bool:
        self.bar.update(self.training_env.num_envs)
        return True

    def _on_training_end(self) -> None:
        self.bar.close()


@contextlib.contextmanager
def own_rng() -> Iterator[None]:
    """Restore the global random, numpy and torch generators afterwards (SB3 reseeds all three)."""
    py, np_state = random.getstate(), np.random.get_state()
    try:
        with torch.random.fork_rng():
            yield
    finally:
        random.setstate(py)
        np.random.set_state(np_state)


def train_director(victim: Victim, context: AttackContext, eps: float, pgd: PGDConfig,
                   config: DirectorConfig, steps: int, warm: dict[str, Any] | None = None) -> dict[str, Any]:
    """PPO on the director's MDP, continuing a previous learner (warm: its policy, Adam state and running
    statistics) or from scratch; returns the learner (director_state gives the Director). The caller's RNG
    state is untouched."""
    env = VecNormalize(DirectorVecEnv(context, victim, eps, pgd, config.n_envs, config.stochastic_victim),
                       gamma=config.gamma, clip_obs=OBS_CLIP, epsilon=OBS_EPS)
    with own_rng():
        model = PPO("MlpPolicy", env, learning_rate=lambda progress: config.lr * progress, n_steps=config.n_steps,
                    batch_size=config.batch_size, n_epochs=config.n_epochs, gamma=config.gamma,
                    gae_lambda=config.gae_lambda, clip_range=config.clip_range, ent_coef=config.ent_coef,
                    use_sde=True, sde_sample_freq=config.sde_sample_freq, policy_kwargs=config.policy_kwargs(),
                    seed=context.seed, device="cpu", verbose=0)
        if warm is not None:
            model.policy.load_state_dict(warm["policy"])
            model.policy.optimizer.load_state_dict(warm["optimizer"])
            env.obs_rms, env.ret_rms = as_running_stats(warm["obs_rms"]), as_running_stats(warm["ret_rms"])
        env.seed(TRAIN_SEED + 1000 * context.seed)  # after PPO's own env.seed(seed): keep off evaluation seeds
        rollout = config.n_envs * config.n_steps  # PPO learns in whole rollouts
        model.learn(total_timesteps=steps, callback=DirectorProgress(
            -(-steps // rollout) * rollout, f"pa-ad director ({victim.threat}-box, eps {eps:g})"))
    env.close()
    return copy.deepcopy({"policy": model.policy.state_dict(), "optimizer": model.policy.optimizer.state_dict(),
                          "obs_rms": running_stats(env.obs_rms), "ret_rms": running_stats(env.ret_rms)})


VALUE_FUNCTION = ("policy.mlp_extractor.value_net.", "policy.value_net.")  # read by PPO's training only


def without_value_function(state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """A director's state_dict as attacking needs it: its PPO value function (half the weights) left out."""
    return {k: v for k, v in state.items() if not k.startswith(VALUE_FUNCTION)}


def director_state(learner: dict[str, Any]) -> dict[str, torch.Tensor]:
    """The Director's state_dict in a learner: the policy weights and the observation statistics."""
    return {**{f"policy.{k}": v for k, v in learner["policy"].items()},
            "obs_mean": learner["obs_rms"]["mean"].float(), "obs_var": learner["obs_rms"]["var"].float()}


def running_stats(rms: RunningMeanStd) -> dict[str, torch.Tensor]:
    """VecNormalize's running mean, variance and count as float64 tensors (a weights-only checkpoint)."""
    return {"mean": torch.tensor(rms.mean, dtype=torch.float64), "var": torch.tensor(rms.var, dtype=torch.float64),
            "count": torch.tensor(rms.count, dtype=torch.float64)}


def as_running_stats(state: dict[str, torch.Tensor]) -> RunningMeanStd:
    """The inverse of running_stats."""
    rms = RunningMeanStd(shape=tuple(state["mean"].shape))
    rms.mean, rms.var, rms.count = state["mean"].numpy().copy(), state["var"].numpy().copy(), float(state["count"])
    return rms


class PAAD(Attack):
    """PA-AD: a PPO director picks the action-space direction, a PGD actor realises it in the eps-ball."""

    name = "pa-ad"

    def __init__(self, eps: float, *, steps: int = 10, step_size: float | None = None, random_start: bool = True,
                 restarts: int = 0, keep_best: bool = False, seed: int | None = None,
                 director_steps: int = DirectorConfig.director_steps, n_envs: int = DirectorConfig.n_envs,
                 lr: float = DirectorConfig.lr, n_steps: int = DirectorConfig.n_steps,
                 clip_range: float = DirectorConfig.clip_range, ent_coef: float = DirectorConfig.ent_coef,
                 log_std_init: float = DirectorConfig.log_std_init,
                 sde_sample_freq: int = DirectorConfig.sde_sample_freq,
                 stochastic_victim: bool = DirectorConfig.stochastic_victim):
        super().__init__(eps)
        self.pgd = pgd_settings(steps, step_size, random_start, restarts, keep_best)
        self.generator = seeded(seed)
        self.config = DirectorConfig(director_steps=int(director_steps), n_envs=int(n_envs), lr=float(lr),
                                     n_steps=int(n_steps), clip_range=float(clip_range), ent_coef=float(ent_coef),
                                     log_std_init=float(log_std_init), sde_sample_freq=int(sde_sample_freq),
                                     stochastic_victim=bool(stochastic_victim))
        self.director: Director | None = None

    def training_steps(self, context: AttackContext) -> int:
        """director_steps scaled by the context's budget."""
        return max(1, round(self.config.director_steps * context.budget))

    def prepare(self, victim: Victim, context: AttackContext) -> None:
        """Train the director for this victim, eps and threat model, or load it from the cache."""
        path = self._director_file(victim, context)
        if path is not None and path.exists():
            state = load_torch(path)["director"]
        else:
            state = director_state(train_director(victim, context, self.eps, self.pgd, self.config,
                                                  self.training_steps(context)))
            if path is not None:
                save_torch(path, {"director": state})
        self.use(state, context.normalizer.dim, victim.actor.act_dim)

    def cache_files(self, victim: Victim, context: AttackContext) -> list[Path]:
        path = self._director_file(victim, context)
        return [] if path is None else [path]

    def _director_file(self, victim: Victim, context: AttackContext) -> Path | None:
        """Where the director for this victim, eps, threat model and budget is cached (None: caching off)."""
        key = {"victim": victim_digest(victim, context.normalizer), "env": context.env_id, "seed": context.seed,
               "eps": self.eps, "threat": victim.threat, "steps": self.training_steps(context),
               "pgd": dataclasses.asdict(self.pgd), "config": dataclasses.asdict(self.config)}
        return cache_file(context, "pa-ad", key)

    def learn(self, victim: Victim, context: AttackContext, warm: dict[str, Any] | None = None) -> dict[str, Any]:
        """Train the director without the cache, continuing warm (an earlier learn's result, PA-ATLA's warm
        start) if given; returns its learner for the next one."""
        learner = train_director(victim, context, self.eps, self.pgd, self.config, self.training_steps(context),
                                 warm)
        self.use(director_state(learner), context.normalizer.dim, victim.actor.act_dim)
        return learner

    def use(self, state: dict[str, torch.Tensor], obs_dim: int, act_dim: int) -> None:
        """Attack with a trained director's state_dict (from prepare, a cache, or a PA-ATLA checkpoint)."""
        director = Director(obs_dim, act_dim, self.config)
        missing, unexpected = director.load_state_dict(state, strict=False)
        if unexpected or not all(k.startswith(VALUE_FUNCTION) for k in missing):
            raise UsageError(f"not a pa-ad director state (missing {missing[:3]}, unexpected {unexpected[:3]})")
        self.director = director.eval().requires_grad_(False)

    def direction(self, s: torch.Tensor) -> torch.Tensor:
        """The director's deterministic direction tanh(mean) for states s (B, D), on their device."""
        if self.director is None:
            raise UsageError("pa-ad needs prepare(victim, context) before it can attack")
        return self.director.to(s.device)(s)

    def perturb(self, victim: Victim, s: torch.Tensor) -> torch.Tensor:
        return steer(victim, s, self.direction(s), self.eps, self.pgd, self.generator)
