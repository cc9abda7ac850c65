"""Stable-Baselines3 SAC, TD3 and PPO models as tirl agents, so `tirl evaluate` and the attacks take them.

`import_model` reads an SB3 .zip without unpickling anything: the JSON `data` entry (policy kwargs,
timesteps, gamma) and `policy.pth` through torch's weights-only loader. The weights are copied into
tirl's networks: the SB3 actor's mu and log_std heads become the tirl actor's last layer (a TD3
actor's pre-tanh output is the mean, with log-std 0, so Action Diff's KL is half the squared change
of the pre-squash action), critics qf0/qf1 become the twin critic, and a TIRL policy's BDR or VQ
(`tirl.integrations.sb3`) becomes the agent's T. SB3 squashed policies and critics work on
actions in [-1, 1] rescaled to the bounds, as tirl's do.

PPO (Gaussian MlpPolicy, no gSDE): its deterministic action is the mean clipped to the action bounds,
not tanh(mean), so its actor is a `ClippedActor` whose mean is SB3's rescaled to tirl's [-1, 1] frame
(the bounds read from the model's saved action space), and its state-independent log-std becomes the
head's bias. PPO has no Q critic: attacks that need one (Min Q and those scoring states by Q) refuse it
with one line (`NoCritic`); Random, Action Diff, Robust Sarsa and PA-AD attack it.

VecNormalize statistics: SB3 saves them as a pickle, which can run code when loaded. They are read
here by a restricted unpickler that builds only numpy arrays, dtypes and scalars and turns every
other class named in the file into an inert record (Python's documented "restricting globals"
technique), and only obs_rms mean/var, epsilon and clip_obs are used. The tirl normalizer then
standardizes exactly as VecNormalize does (std = sqrt(var + epsilon), no floor), except that it does
not clip at clip_obs (10 std by default); eps is in those std units. Without a VecNormalize file
the normalizer is the identity and eps is in raw observation units.
"""

from __future__ import annotations

import io
import json
import pickle
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import torch

from torch import nn

from tirl.agent.networks import Actor, EnsembleLinear
from tirl.agent.sac import SAC, SACConfig
from tirl.envs import spaces
from tirl.errors import UsageError
from tirl.normalizer import Normalizer
from tirl.run import RunDir, TrainConfig, agent_state, build_agent

ALGOS = ("sac", "td3", "ppo")
TRANSFORM_PREFIX = {"sac": "actor.features_extractor.transform.", "td3": "actor.features_extractor.transform.",
                    "ppo": "pi_features_extractor.transform."}
_SAFE_GLOBALS = {(m, n) for m in ("numpy", "numpy.core.multiarray", "numpy._core.multiarray", "numpy.core.numeric",
                                   "numpy._core.numeric")
                 for n in ("ndarray", "dtype", "_reconstruct", "scalar", "_frombuffer")}


def read_zip(path: Path) -> tuple[dict[str, Any], dict[str, torch.Tensor], dict[str, Any]]:
    """(data JSON, policy state dict, pytorch variables) of an SB3 .zip, nothing unpickled."""
    try:
        with zipfile.ZipFile(path) as z:
            data = json.loads(z.read("data"))
            policy = torch.load(io.BytesIO(z.read("policy.pth")), map_location="cpu", weights_only=True)
            names = z.namelist()
            variables = (torch.load(io.BytesIO(z.read("pytorch_variables.pth")), map_location="cpu", weights_only=True)
                         if "pytorch_variables.pth" in names else {})
    except FileNotFoundError:
        raise UsageError(f"missing file {path}") from None
    except (zipfile.BadZipFile, KeyError, json.JSONDecodeError, RuntimeError, pickle.UnpicklingError) as e:
        raise UsageError(f"{path} is not a Stable-Baselines3 model file ({str(e).splitlines()[0][:120]})") from None
    return data, policy, variables


class _Inert:
    """Stands in for any class a VecNormalize pickle names: stores what it is given, runs nothing."""

    def __init__(self, *args, **kwargs):
        self.args, self.items = args, {}

    def __setstate__(self, state: Any) -> None:
        for part in state if isinstance(state, tuple) else (state,):
            if isinstance(part, dict):
                self.__dict__.update(part)

    def __setitem__(self, key: Any, value: Any) -> None:
        self.items[key] = value

    def append(self, value: Any) -> None:
        self.items[len(self.items)] = value

    def extend(self, values: Any) -> None:
        for value in values:
            self.append(value)


class _RestrictedUnpickler(pickle.Unpickler):
    def find_class(self, module: str, name: str) -> Any:
        if (module, name) in _SAFE_GLOBALS:
            return super().find_class(module, name)
        return type(name, (_Inert,), {})


def read_vecnormalize(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(mean, std) of a saved VecNormalize's observation statistics, read without running its pickle."""
    try:
        with open(path, "rb") as f:
            vec = _RestrictedUnpickler(f).load()
        rms = vec.obs_rms
        mean, var = np.asarray(rms.mean, np.float64), np.asarray(rms.var, np.float64)
        epsilon, norm_obs = float(vec.epsilon), bool(vec.norm_obs)
    except FileNotFoundError:
        raise UsageError(f"missing file {path}") from None
    except Exception as e:  # any malformed or foreign pickle
        raise UsageError(f"{path} is not a VecNormalize file with Box observation statistics "
                         f"({type(e).__name__}: {str(e)[:100]})") from None
    if not norm_obs:
        return np.zeros_like(mean), np.ones_like(mean)
    return mean, np.sqrt(var + epsilon)


def vecnormalize_normalizer(mean: np.ndarray, std: np.ndarray) -> Normalizer:
    """A frozen tirl Normalizer computing (obs - mean) / std exactly (no std floor)."""
    normalizer = Normalizer(len(mean), std_floor=0.0)
    normalizer.count, normalizer.mean, normalizer.m2 = 1, mean.astype(np.float64), (std.astype(np.float64) ** 2)
    normalizer.freeze()
    return normalizer


def _linears(state: dict[str, torch.Tensor], prefix: str) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """The (weight, bias) pairs of an SB3 nn.Sequential of Linear/activation layers, in order."""
    indices = sorted({int(k[len(prefix):].split(".")[0]) for k in state if k.startswith(prefix)
                      and k.endswith(".weight")})
    return [(state[f"{prefix}{i}.weight"], state[f"{prefix}{i}.bias"]) for i in indices]


def _set(layer: EnsembleLinear, members: list[tuple[torch.Tensor, torch.Tensor]]) -> None:
    """Copy torch Linear (out, in) weights of each ensemble member into a tirl ensemble layer."""
    if tuple(layer.weight.shape) != (len(members), members[0][0].shape[1], members[0][0].shape[0]):
        raise UsageError("SB3 network shapes do not match the tirl networks (net_arch differs between actor "
                         "and critic, or the environment differs)")
    with torch.no_grad():
        layer.weight.copy_(torch.stack([w.T for w, _ in members]))
        layer.bias.copy_(torch.stack([b[None] for _, b in members]))


def algo_of(policy: dict[str, torch.Tensor]) -> str:
    """sac, td3 or ppo, from the policy's parameter names."""
    if "actor.log_std.weight" in policy:
        return "sac"
    if "actor_target.mu.0.weight" in policy:
        return "td3"
    if "action_net.weight" in policy and policy.get("log_std", torch.zeros(0, 0)).dim() == 1:
        return "ppo"
    raise UsageError("only SB3 SAC (without gSDE), TD3 and PPO (Gaussian, without gSDE) models can be imported")


def action_bounds(data: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """The (low, high) of the model's Box action space, from the readable fields SB3 saves beside its pickle."""
    try:
        space = data["action_space"]
        return tuple(np.array(space[k].strip("[]").split(), dtype=np.float32) for k in ("low", "high"))
    except (KeyError, AttributeError, ValueError):
        raise UsageError("the PPO model's action space has no readable Box bounds") from None


def actor_layers(policy: dict[str, torch.Tensor], algo: str,
                 data: dict[str, Any]) -> list[list[tuple[torch.Tensor, torch.Tensor]]]:
    """The tirl actor's layers (one member each): hidden layers, then [mu | log_std] as one layer."""
    if algo == "sac":
        hidden = _linears(policy, "actor.latent_pi.")
        mu, log_std = (policy["actor.mu.weight"], policy["actor.mu.bias"]), (policy["actor.log_std.weight"],
                                                                             policy["actor.log_std.bias"])
    elif algo == "td3":
        *hidden, mu = _linears(policy, "actor.mu.")
        log_std = (torch.zeros_like(mu[0]), torch.zeros_like(mu[1]))
    else:
        hidden = _linears(policy, "mlp_extractor.policy_net.")
        low, high = (torch.as_tensor(b) for b in action_bounds(data))
        center, half = (high + low) / 2, (high - low) / 2  # SB3 acts in env units, tirl in [-1, 1]
        weight, bias = policy["action_net.weight"], policy["action_net.bias"]
        mu = (weight / half[:, None], (bias - center) / half)
        log_std = (torch.zeros_like(weight), policy["log_std"] - half.log())
    head = (torch.cat([mu[0], log_std[0]]), torch.cat([mu[1], log_std[1]]))
    return [[layer] for layer in [*hidden, head]]


def critic_layers(policy: dict[str, torch.Tensor], prefix: str) -> list[list[tuple[torch.Tensor, torch.Tensor]]]:
    """The twin critic's layers: members qf0 and qf1 of the SB3 ContinuousCritic."""
    if any(k.startswith(f"{prefix}.qf2.") for k in policy):
        raise UsageError("only n_critics=2 SB3 models can be imported")
    return [list(pair) for pair in zip(_linears(policy, f"{prefix}.qf0."), _linears(policy, f"{prefix}.qf1."),
                                       strict=True)]


def transform_settings(data: dict[str, Any], algo: str) -> dict[str, Any]:
    """TrainConfig defense fields from a TIRL policy's saved `transform` kwarg (none for plain SB3)."""
    kwargs = data.get("policy_kwargs", {})
    activation = str(kwargs.get("activation_fn", "Tanh" if algo == "ppo" else "ReLU"))  # SB3's defaults
    if "ReLU" not in activation:
        raise UsageError(f"only ReLU SB3 networks can be imported, this model uses {activation} "
                         "(train with policy_kwargs activation_fn=torch.nn.ReLU)")
    spec = kwargs.get("transform")
    if spec is None:
        return {"defense": "none"}
    return {k: spec[k] for k in ("defense", "bin_width", "codebook_size", "bdr_mode") if k in spec}


def to_tirl(env_id: str, data: dict[str, Any], policy: dict[str, torch.Tensor],
            variables: dict[str, Any]) -> tuple[SAC, TrainConfig]:
    """A tirl SAC agent (eval-ready) holding the SB3 model's actor, critics and T, and its config."""
    algo = algo_of(policy)
    actor = actor_layers(policy, algo, data)
    hidden = tuple(int(w.shape[0]) for [(w, _)] in actor[:-1])
    settings = transform_settings(data, algo)
    if settings["defense"] == "vq":
        settings["codebook_size"] = int(policy[TRANSFORM_PREFIX[algo] + "codebook"].shape[0])
    config = TrainConfig(env_id=env_id, **settings, steps=max(int(data.get("num_timesteps", 1)), 1),
                         warmup_steps=int(data.get("learning_starts", 0)), origin=f"sb3-{algo}",
                         sac=SACConfig(hidden=hidden, gamma=float(data.get("gamma", 0.99)),
                                       tau=float(data.get("tau", 0.005)),
                                       batch_size=int(data.get("batch_size", 256)))).resolved()
    obs_dim, act_dim = spaces(env_id)
    if actor[0][0][0].shape[1] != obs_dim or actor[-1][0][0].shape[0] != 2 * act_dim:
        raise UsageError(f"the SB3 model's observation/action sizes do not match {env_id} ({obs_dim}, {act_dim})")
    agent, _ = build_agent(config)
    for layer, members in zip(agent.actor.net.layers, actor, strict=True):
        _set(layer, members)
    for net, prefix in ((agent.critic, "critic"), (agent.critic_target, "critic_target")) if algo != "ppo" else ():
        for layer, members in zip(net.net.layers, critic_layers(policy, prefix), strict=True):
            _set(layer, members)
    prefix = TRANSFORM_PREFIX[algo]
    agent.transform.load_state_dict({k[len(prefix):]: v for k, v in policy.items() if k.startswith(prefix)})
    if "log_ent_coef" in variables:
        with torch.no_grad():
            agent.log_alpha.copy_(variables["log_ent_coef"].detach().reshape(1))
    return agent.eval(), config


class ClippedActor(Actor):
    """A PPO policy as tirl's actor: Gaussian (mean, log-std) in [-1, 1] units; it acts clip(mean, -1, 1)."""

    def deterministic(self, x: torch.Tensor) -> torch.Tensor:
        return self(x)[0].clamp(-1.0, 1.0)


class NoCritic(nn.Module):
    """Stands where a PPO model would need a Q critic: an attack that asks for Q values gets one clear line."""

    def forward(self, s: torch.Tensor, a: torch.Tensor, detach: bool = False) -> torch.Tensor:
        raise UsageError("this agent is an imported SB3 PPO model, which has no Q critic; attacks that need one "
                         "(min-q, worst-of, the searches) cannot run; valid: random, action-diff, robust-sarsa, pa-ad")


def as_ppo(agent: SAC) -> SAC:
    """Give a freshly built agent a PPO model's parts: the clipped actor and no Q critic."""
    agent.actor = ClippedActor(agent.ensemble, agent.obs_dim, agent.act_dim, agent.config.hidden)
    agent.critic = NoCritic()
    return agent


def load_sb3(model: Path, env_id: str, vecnormalize: Path | None = None) -> tuple[SAC, Normalizer, TrainConfig]:
    """An SB3 SAC/TD3 .zip (and optional VecNormalize .pkl) as a tirl agent, frozen normalizer and config."""
    data, policy, variables = read_zip(Path(model))
    agent, config = to_tirl(env_id, data, policy, variables)
    if vecnormalize is None:
        normalizer = vecnormalize_normalizer(np.zeros(agent.obs_dim), np.ones(agent.obs_dim))
    else:
        normalizer = vecnormalize_normalizer(*read_vecnormalize(Path(vecnormalize)))
    if normalizer.dim != agent.obs_dim:
        raise UsageError(f"the VecNormalize statistics have dim {normalizer.dim}, the model needs {agent.obs_dim}")
    return agent, normalizer, config


def import_model(model: Path, env_id: str, out: Path, vecnormalize: Path | None = None) -> RunDir:
    """Write a tirl run directory (config + one checkpoint, no replay) for an SB3 model."""
    agent, normalizer, config = load_sb3(model, env_id, vecnormalize)
    run = RunDir(Path(out))
    if run.exists() or (run.path.exists() and any(run.path.iterdir())):
        raise UsageError(f"{out} exists and is not empty; choose another --out")
    run.path.mkdir(parents=True, exist_ok=True)
    run.write_config(config)
    state = agent_state(agent, normalizer)
    del state["optimizer"]
    run.save_checkpoint(config.steps, state, replay=None)
    return run
