"""Soft Actor-Critic with a transformation T on the actor's input (paper Algorithm 1).

The critics see the standardized, untransformed state s; the actor sees T(s). One update is one
fused backward pass: critic, actor (through detached critic weights) and temperature losses are
summed, and a single Adam steps all parameters (Adam is per-element, so this equals three Adams
with the same learning rate). With `bf16` the update's matmuls run under bf16 autocast (AMX on
recent Xeons, or CUDA); the networks return fp32, so losses, targets and the weights stay fp32.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Callable

import torch
from torch import nn

from tirl.agent.networks import Actor, TwinCritic
from tirl.transforms import Transform


@dataclass(frozen=True)
class SACConfig:
    """Haarnoja et al. (2018) hyperparameters."""

    hidden: tuple[int, ...] = (256, 256)
    lr: float = 3e-4
    batch_size: int = 256
    gamma: float = 0.99
    tau: float = 0.005
    init_alpha: float = 1.0


class SAC(nn.Module):
    """Actor, twin critics, target critics and learned temperature for E ensemble members."""

    def __init__(self, obs_dim: int, act_dim: int, transform: Transform, config: SACConfig = SACConfig(),
                 ensemble: int = 1, bf16: bool = False):
        super().__init__()
        self.config, self.ensemble, self.bf16 = config, ensemble, bf16
        self.obs_dim, self.act_dim = obs_dim, act_dim
        self.transform = transform
        self.actor = Actor(ensemble, obs_dim, act_dim, config.hidden)
        self.critic = TwinCritic(ensemble, obs_dim, act_dim, config.hidden)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self.log_alpha = nn.Parameter(torch.full((ensemble,), float(torch.tensor(config.init_alpha).log())))
        self.target_entropy = -float(act_dim)
        params = [*self.actor.parameters(), *self.critic.parameters(), self.log_alpha, *transform.parameters()]
        self.optimizer = torch.optim.Adam(params, lr=config.lr, fused=True)

    @property
    def device(self) -> torch.device:
        """Where the networks live (tirl.device)."""
        return self.log_alpha.device

    def policy_input(self, s: torch.Tensor) -> torch.Tensor:
        """T(s): what the actor sees, always in fp32 (BDR bins and nearest codewords stay exact)."""
        with torch.autocast(self.device.type, enabled=False):
            return self.transform(s)

    @torch.no_grad()
    def act(self, s: torch.Tensor, deterministic: bool) -> torch.Tensor:
        """Actions in [-1, 1] for standardized states s of shape (E, B, D)."""
        x = self.policy_input(s)
        return self.actor.deterministic(x) if deterministic else self.actor.sample(x)[0]

    def update(self, s: torch.Tensor, a: torch.Tensor, r: torch.Tensor, s2: torch.Tensor,
               terminated: torch.Tensor,
               actor_regularizer: Callable[[torch.Tensor], torch.Tensor] | None = None) -> dict[str, torch.Tensor]:
        """One gradient step on a batch of shape (E, B, .); returns each member's detached losses, (E,) each
        (no sync).

        actor_regularizer(s), if given, is an extra actor loss per member (E,) on the batch states, e.g. the
        SA regularizer of `tirl.agent.sa`; it joins the same fused backward.
        """
        with torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=self.bf16):
            loss, metrics = self.losses(s, a, r, s2, terminated, actor_regularizer)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        with torch.no_grad():
            torch._foreach_lerp_(list(self.critic_target.parameters()), list(self.critic.parameters()),
                                 self.config.tau)
        return metrics

    def losses(self, s: torch.Tensor, a: torch.Tensor, r: torch.Tensor, s2: torch.Tensor, terminated: torch.Tensor,
               actor_regularizer: Callable[[torch.Tensor], torch.Tensor] | None) -> tuple[torch.Tensor, dict]:
        """The critic, actor, temperature (and regularizer, transformation) losses summed over members, and
        each member's values."""
        alpha = self.log_alpha.exp().detach()[:, None]
        with torch.no_grad():
            a2, logp2 = self.actor.sample(self.policy_input(s2))
            q_next = self.critic_target(s2, a2).min(dim=1).values - alpha * logp2
            y = r + self.config.gamma * (1.0 - terminated) * q_next
        q = self.critic(s, a)
        critic_loss = ((q - y[:, None]) ** 2).mean(-1).sum(-1)

        a_pi, logp = self.actor.sample(self.policy_input(s))
        q_pi = self.critic(s, a_pi, detach=True).min(dim=1).values
        actor_loss = (alpha * logp - q_pi).mean(-1)
        alpha_loss = -(self.log_alpha[:, None] * (logp.detach() + self.target_entropy)).mean(-1)

        loss = critic_loss.sum() + actor_loss.sum() + alpha_loss.sum()
        extra = {}
        if actor_regularizer is not None:
            reg_loss = actor_regularizer(s)
            loss = loss + reg_loss.sum()
            extra["loss/actor_reg"] = reg_loss.detach()
        transform_loss = self.transform.loss(s)
        if transform_loss is not None:
            loss = loss + transform_loss
        return loss, {
            "loss/critic": critic_loss.detach(),
            "loss/actor": actor_loss.detach(),
            "loss/alpha": alpha_loss.detach(),
            "alpha": alpha[:, 0],
            "q/mean": q.detach().mean((1, 2)),
            **extra,
        }
