"""Ensemble MLPs: every weight carries a leading ensemble dimension (seeds, twin critics), so
several networks run as one batched matmul (`baddbmm`)."""

from __future__ import annotations

import math

import torch
from torch import nn

LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0


class EnsembleLinear(nn.Module):
    """E independent linear layers: (E, B, in) -> (E, B, out), initialised like nn.Linear; `members` (indices)
    runs only those members' layers on an (E', B, in) batch. One-output layers skip the batched GEMM."""

    def __init__(self, ensemble: int, in_features: int, out_features: int):
        super().__init__()
        bound = 1.0 / math.sqrt(in_features)
        self.weight = nn.Parameter(torch.empty(ensemble, in_features, out_features).uniform_(-bound, bound))
        self.bias = nn.Parameter(torch.empty(ensemble, 1, out_features).uniform_(-bound, bound))

    def forward(self, x: torch.Tensor, detach: bool = False, members: torch.Tensor | None = None) -> torch.Tensor:
        w, b = (self.weight.detach(), self.bias.detach()) if detach else (self.weight, self.bias)
        if members is not None:
            w, b = w[members], b[members]
        if w.shape[-1] == 1:  # a one-output head (the critics'): a product and a sum, 2-4x faster than
            return (x * w.transpose(1, 2)).sum(-1, keepdim=True) + b  # MKL's batched GEMM at N = 1
        return torch.baddbmm(b, x, w)


class EnsembleMLP(nn.Module):
    """in -> hidden -> ... -> out with ReLU, E members; `detach` blocks weight gradients only. The ReLU is in
    place: baddbmm's backward does not read its output, so no second activation buffer is allocated."""

    def __init__(self, ensemble: int, in_features: int, out_features: int, hidden: tuple[int, ...] = (256, 256)):
        super().__init__()
        sizes = (in_features, *hidden, out_features)
        self.layers = nn.ModuleList(EnsembleLinear(ensemble, a, b) for a, b in zip(sizes[:-1], sizes[1:]))

    def forward(self, x: torch.Tensor, detach: bool = False, members: torch.Tensor | None = None) -> torch.Tensor:
        for layer in self.layers[:-1]:
            x = torch.relu_(layer(x, detach, members))
        return self.layers[-1](x, detach, members)


class Actor(nn.Module):
    """Tanh-Gaussian policy: (E, B, D) transformed states -> pre-squash mean and log-std."""

    def __init__(self, ensemble: int, obs_dim: int, act_dim: int, hidden: tuple[int, ...] = (256, 256)):
        super().__init__()
        self.act_dim = act_dim
        self.net = EnsembleMLP(ensemble, obs_dim, 2 * act_dim, hidden)

    def forward(self, x: torch.Tensor, members: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Pre-squash mean and log-std; `members`: only those members' policies, on their (E', B, D) slices."""
        mean, log_std = self.net(x, members=members).float().split(self.act_dim, dim=-1)  # fp32 under bf16 autocast
        return mean, log_std.clamp(LOG_STD_MIN, LOG_STD_MAX)

    def sample(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Reparameterized action tanh(mu + sigma * n) and its log-probability (E, B)."""
        mean, log_std = self(x)
        u = mean + log_std.exp() * torch.randn_like(mean)
        normal_logp = -0.5 * ((u - mean) / log_std.exp()) ** 2 - log_std - 0.5 * math.log(2 * math.pi)
        # log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u)), stable for large |u|
        squash = 2.0 * (math.log(2.0) - u - nn.functional.softplus(-2.0 * u))
        return torch.tanh(u), (normal_logp - squash).sum(-1)

    def deterministic(self, x: torch.Tensor) -> torch.Tensor:
        """tanh(mu): the evaluation action."""
        return torch.tanh(self(x)[0])


class TwinCritic(nn.Module):
    """Two Q networks per ensemble member fused into one 2E-member MLP: returns (E, 2, B)."""

    def __init__(self, ensemble: int, obs_dim: int, act_dim: int, hidden: tuple[int, ...] = (256, 256)):
        super().__init__()
        self.ensemble = ensemble
        self.net = EnsembleMLP(2 * ensemble, obs_dim + act_dim, 1, hidden)

    def forward(self, s: torch.Tensor, a: torch.Tensor, detach: bool = False) -> torch.Tensor:
        x = torch.cat([s, a], dim=-1)  # (E, B, D+A)
        x = x.unsqueeze(1).expand(-1, 2, -1, -1).reshape(2 * self.ensemble, x.shape[1], x.shape[2])
        return self.net(x, detach).float().reshape(self.ensemble, 2, -1)  # fp32 even under bf16 autocast
