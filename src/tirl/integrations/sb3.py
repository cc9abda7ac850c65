"""TIRL as a Stable-Baselines3 plug-in: BDR or VQ on the actor's input only, for SB3 SAC, TD3 and PPO.

The data flow is the paper's: env -> VecNormalize -> T -> actor, while the critics (SAC, TD3) and
the value net (PPO) see the untransformed state. Each policy class here is its SB3 parent with the
actor's features extractor replaced by `TransformExtractor` (features extractors are never shared,
so the critics keep SB3's plain flatten extractor). The transformations are tirl's own
(`tirl.transforms.BDR`, `tirl.transforms.VQ` in k-means mode): no re-implementation.

    from tirl.integrations.sb3 import CodebookCallback, TIRLSACPolicy, transform_spec
    model = SAC(TIRLSACPolicy, VecNormalize(env, norm_reward=False),
                policy_kwargs={"transform": transform_spec("vq", codebook_size=2000)})
    model.learn(50_000, callback=CodebookCallback())

`CodebookCallback` keeps the VQ codebook learning as tirl's trainer does: `initialize` from the
standardized replay states when updates start (off-policy) or from the first rollout (PPO), then one
mini-batch k-means step (`transform.learn`) per gradient step on a replay batch, or per minibatch
of each rollout (PPO). By default it also freezes the VecNormalize statistics at that moment, so
the codebook and BDR bins live in one fixed frame (tirl's `--norm-freeze warmup`). Before the VQ
codebook is initialised it is all zeros: SAC and TD3 act uniformly at random then (learning_starts),
and PPO's first rollout acts on a constant input. Whether the codebook is initialised is the VQ's own
`initialized` buffer, saved with the policy, so `SAC.load(...)` then `learn(callback=CodebookCallback())`
keeps training the loaded codebook; a VQ policy trained without the callback warns.

Without VecNormalize the transformation sees raw observations, and BDR bin widths, the codebook
and attack eps are in raw units. `tirl sb3 import` turns a trained SAC, TD3 or PPO model into a tirl run
directory, so `tirl evaluate` and the attacks take it (`tirl.integrations.sb3_import`).
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.policies import ActorCriticPolicy, BasePolicy
from stable_baselines3.common.preprocessing import get_flattened_obs_dim
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.sac.policies import SACPolicy
from stable_baselines3.td3.policies import TD3Policy

from tirl.envs import make_env
from tirl.errors import UsageError
from tirl.presets import preset
from tirl.transforms import VQ, Transform, make_transform
from tirl.transforms.bdr import BDR_MODES

PLUGIN_DEFENSES = ("bdr", "vq")


def transform_spec(defense: str, *, bin_width: float | None = None, codebook_size: int | None = None,
                   bdr_mode: str = "round") -> dict[str, Any]:
    """The JSON-able `transform` policy kwarg (saved in the SB3 .zip) for BDR(bin_width) or VQ(codebook_size)."""
    if defense not in PLUGIN_DEFENSES:
        raise UsageError(f"unknown plug-in defense {defense!r}; valid: {', '.join(PLUGIN_DEFENSES)}")
    if defense == "bdr" and (bin_width is None or not bin_width > 0):
        raise UsageError(f"BDR needs a bin width > 0, got {bin_width}")
    if defense == "bdr" and bdr_mode not in BDR_MODES:
        raise UsageError(f"unknown BDR mode {bdr_mode!r}; valid: {', '.join(BDR_MODES)}")
    if defense == "vq" and (codebook_size is None or codebook_size < 1):
        raise UsageError(f"VQ needs a codebook size >= 1, got {codebook_size}")
    if defense == "bdr":
        return {"defense": "bdr", "bin_width": float(bin_width), "bdr_mode": bdr_mode}
    return {"defense": "vq", "codebook_size": int(codebook_size)}


def build_transform(spec: dict[str, Any], obs_dim: int) -> Transform:
    """tirl's transformation for a spec from `transform_spec` (VQ always in k-means mode)."""
    spec = transform_spec(**spec)
    return make_transform(spec["defense"], obs_dim, bin_width=spec.get("bin_width", 1.0),
                          codebook_size=spec.get("codebook_size", 1), bdr_mode=spec.get("bdr_mode", "round"))


class TransformExtractor(BaseFeaturesExtractor):
    """Features T(flatten(obs)): the actor's input. Several extractors may share one transform."""

    def __init__(self, observation_space: gym.Space, transform: Transform):
        super().__init__(observation_space, get_flattened_obs_dim(observation_space))
        self.transform = transform

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.transform(obs.flatten(1).float())


class _ActorTransform:
    """Mixin: after SB3 builds the policy, put one shared T in front of every actor network."""

    actor_attributes: tuple[str, ...] = ()

    def __init__(self, *args, transform: dict[str, Any], **kwargs):
        if kwargs.setdefault("share_features_extractor", False):
            raise UsageError("TIRL policies need share_features_extractor=False: "
                             "critics must see the untransformed state")
        super().__init__(*args, **kwargs)
        self.transform_kwargs = dict(transform)
        self.codebook_callback = False  # set by CodebookCallback while it keeps T learning
        shared = build_transform(self.transform_kwargs, get_flattened_obs_dim(self.observation_space))
        for name in self.actor_attributes:
            extractor = TransformExtractor(self.observation_space, shared)
            if name.endswith("features_extractor"):  # PPO: the policy branch's extractor itself
                setattr(self, name, extractor)
            else:
                getattr(self, name).features_extractor = extractor

    def _get_constructor_parameters(self) -> dict[str, Any]:
        return {**super()._get_constructor_parameters(), "transform": self.transform_kwargs}

    def set_training_mode(self, mode: bool) -> None:
        """SB3 calls this before each gradient phase: warn if a learned codebook is not kept learning."""
        if mode and not self.codebook_callback and isinstance(actor_transform(self), VQ):
            warnings.warn("VQ policy trained without CodebookCallback: the codebook stays as it is "
                          "(all zeros if never initialised); pass callback=CodebookCallback() to learn()",
                          stacklevel=2)
        super().set_training_mode(mode)


class TIRLSACPolicy(_ActorTransform, SACPolicy):
    """SB3's SAC policy with T on the actor's input; kwarg transform=transform_spec(...)."""

    actor_attributes = ("actor",)


class TIRLTD3Policy(_ActorTransform, TD3Policy):
    """SB3's TD3 policy with T on the actor's (and target actor's) input."""

    actor_attributes = ("actor", "actor_target")


class TIRLPPOPolicy(_ActorTransform, ActorCriticPolicy):
    """SB3's PPO policy with T on the policy branch; the value net sees the untransformed state."""

    actor_attributes = ("features_extractor", "pi_features_extractor")


def actor_transform(policy: BasePolicy) -> Transform:
    """The T in front of a TIRL policy's actor."""
    on_policy = isinstance(policy, ActorCriticPolicy)
    extractor = policy.pi_features_extractor if on_policy else policy.actor.features_extractor
    if not isinstance(extractor, TransformExtractor):
        raise UsageError(f"{type(policy).__name__} is not a TIRL policy "
                         "(use TIRLSACPolicy, TIRLTD3Policy or TIRLPPOPolicy)")
    return extractor.transform


class CodebookCallback(BaseCallback):
    """Keeps T learning during `model.learn`: initialize once (unless T's saved state says it is), then
    k-means steps on the agent's own batches."""

    def __init__(self, batch_size: int | None = None, freeze_normalizer: bool = True, verbose: int = 0):
        super().__init__(verbose)
        self.batch_size, self.freeze_normalizer = batch_size, freeze_normalizer

    def _init_callback(self) -> None:
        self.transform = actor_transform(self.model.policy)

    def _on_training_start(self) -> None:
        self.model.policy.codebook_callback = True

    def _on_training_end(self) -> None:
        self.model.policy.codebook_callback = False

    @property
    def initialized(self) -> bool:
        """Whether T holds data-dependent state already (VQ's saved flag; BDR has none to set up)."""
        return bool(getattr(self.transform, "initialized", True))

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        if isinstance(self.model, OffPolicyAlgorithm):
            self._off_policy()
        else:
            self._on_policy()

    def _start(self, states: np.ndarray | None) -> None:
        """Initialise T from standardized states unless it is already, and freeze the normalizer (its
        frame is now T's)."""
        if states is not None:
            self.transform.initialize(torch.as_tensor(states, dtype=torch.float32))
        vec_normalize = self.model.get_vec_normalize_env()
        if self.freeze_normalizer and vec_normalize is not None:
            vec_normalize.training = False

    def _learn(self, states: torch.Tensor) -> None:
        for key, value in self.transform.learn(states.flatten(1).float()).items():
            self.logger.record(key, value)

    def _off_policy(self) -> None:
        model = self.model
        if model.num_timesteps <= model.learning_starts:  # SB3 trains only past learning_starts
            return
        vec_normalize = model.get_vec_normalize_env()
        states = None
        if not self.initialized:
            buffer = model.replay_buffer
            stored = buffer.observations[: buffer.buffer_size if buffer.full else buffer.pos]
            stored = stored.reshape(-1, *buffer.obs_shape)
            states = stored if vec_normalize is None else vec_normalize.normalize_obs(stored)
            states = states.reshape(len(states), -1)
        self._start(states)
        for _ in range(max(model.gradient_steps, 1)):
            batch = model.replay_buffer.sample(self.batch_size or model.batch_size, env=vec_normalize)
            self._learn(batch.observations)

    def _on_policy(self) -> None:
        buffer = self.model.rollout_buffer  # holds the standardized observations the policy saw
        states = torch.as_tensor(buffer.observations.reshape(-1, int(np.prod(buffer.obs_shape))))
        self._start(None if self.initialized else states.numpy())
        size = self.batch_size or self.model.batch_size
        for chunk in torch.randperm(len(states)).split(size):
            self._learn(states[chunk])


def train(algo: str, env_id: str, defense: str, out: Path, *, steps: int, bin_width: float | None = None,
          codebook_size: int | None = None, learning_starts: int | None = None, seed: int = 0) -> dict[str, Path]:
    """Train SB3 SAC/TD3/PPO with T on the actor input on VecNormalize'd observations; save model and statistics."""
    from stable_baselines3 import PPO, SAC, TD3
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    p = preset(env_id)
    algos = {"sac": (SAC, TIRLSACPolicy), "td3": (TD3, TIRLTD3Policy), "ppo": (PPO, TIRLPPOPolicy)}
    if algo not in algos:
        raise UsageError(f"unknown SB3 algorithm {algo!r}; valid: {', '.join(algos)}")
    if steps < 1:
        raise UsageError(f"--steps must be >= 1, got {steps}")
    out = Path(out)
    if out.exists() and any(out.iterdir()):
        raise UsageError(f"{out} exists and is not empty; choose another --out")
    spec = transform_spec(defense, bin_width=p.bin_width if bin_width is None else bin_width,
                          codebook_size=p.codebook_size if codebook_size is None else codebook_size)
    env = VecNormalize(DummyVecEnv([lambda: make_env(env_id, seed)]), norm_reward=False)
    env.seed(seed)
    cls, policy = algos[algo]
    extra = {} if algo == "ppo" else {"learning_starts": p.warmup_steps if learning_starts is None else learning_starts}
    model = cls(policy, env, policy_kwargs={"transform": spec, "activation_fn": torch.nn.ReLU}, seed=seed,
                **extra)  # ReLU, as tirl's networks (PPO's default is Tanh), so `tirl sb3 import` takes every model
    model.learn(steps, callback=CodebookCallback())
    paths = {"model": out / "model.zip", "vecnormalize": out / "vecnormalize.pkl"}
    out.mkdir(parents=True, exist_ok=True)
    model.save(paths["model"])
    env.save(paths["vecnormalize"])
    return paths
