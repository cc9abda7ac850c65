"""Autoencoder-styled denoisers T_d (paper TIRL-AED, TIRL-VAED): map a perturbed state s~ back to s.

They follow the second principle of the paper: T_t is the identity (the agent is trained without a
defense) and T_d, used at test time only, minimizes ||s - T_d(s~)||. `forward` is the deterministic
test-time map (the VAE decodes its latent mean) and is an ordinary differentiable module, so a
white-box attacker back-propagates through it by real autograd. `objective` is the training loss.
Sizes follow the official code: encoder D-64-32-32, decoder 32-64-D, ReLU.
"""

from __future__ import annotations

import torch
from torch import nn

from tirl.errors import UsageError
from tirl.transforms.base import Transform

HIDDEN, LATENT = 64, 32
VAE_BETA = 1e-4  # the paper's beta for TIRL-VAED
HEAD_INIT = 1e-3  # official code: mu / logvar heads start at U(-1e-3, 1e-3)


def squared_error(x: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
    """||x - s||_2^2 per row: the paper's reconstruction term."""
    return ((x - s) ** 2).sum(-1)


def decoder(dim: int) -> nn.Sequential:
    """32 -> 64 -> D, ReLU between."""
    return nn.Sequential(nn.Linear(LATENT, HIDDEN), nn.ReLU(), nn.Linear(HIDDEN, dim))


class Denoiser(Transform):
    """Common base: a reconstruction network s~ -> s with a training objective."""

    kind = "base"

    def __init__(self, dim: int):
        super().__init__()
        if dim < 1:
            raise UsageError(f"denoiser state dimension must be >= 1, got {dim}")
        self.dim = int(dim)

    def objective(self, s_tilde: torch.Tensor, s: torch.Tensor) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Scalar training loss on (perturbed, clean) batches and its detached parts."""
        raise NotImplementedError

    def extra_repr(self) -> str:
        return f"dim={self.dim}"


class AE(Denoiser):
    """TIRL-AED: min E ||s - D(E(s~))||^2."""

    name, kind = "aed", "ae"

    def __init__(self, dim: int):
        super().__init__(dim)
        self.encoder = nn.Sequential(nn.Linear(dim, HIDDEN), nn.ReLU(), nn.Linear(HIDDEN, LATENT), nn.ReLU(),
                                     nn.Linear(LATENT, LATENT), nn.ReLU())
        self.decoder = decoder(dim)

    def forward(self, s: torch.Tensor) -> torch.Tensor:
        return self.decoder(self.encoder(s))

    def objective(self, s_tilde: torch.Tensor, s: torch.Tensor) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        recon = squared_error(self(s_tilde), s).mean()
        return recon, {"recon": recon.detach()}


class VAE(Denoiser):
    """TIRL-VAED: min E_q[||s - D(z)||^2] + beta KL(q(z|s~) || N(0, I)); test time decodes the mean of q.

    The paper's -log D(s|z) is taken as a Gaussian with variance 1/2, i.e. the AE's squared error.
    """

    name, kind = "vaed", "vae"

    def __init__(self, dim: int, beta: float = VAE_BETA):
        super().__init__(dim)
        if not beta >= 0:
            raise UsageError(f"VAE beta must be >= 0, got {beta}")
        self.beta = float(beta)
        self.encoder = nn.Sequential(nn.Linear(dim, HIDDEN), nn.ReLU(), nn.Linear(HIDDEN, LATENT), nn.ReLU())
        self.mu, self.logvar = nn.Linear(LATENT, LATENT), nn.Linear(LATENT, LATENT)
        for head in (self.mu, self.logvar):
            nn.init.uniform_(head.weight, -HEAD_INIT, HEAD_INIT)
            nn.init.uniform_(head.bias, -HEAD_INIT, HEAD_INIT)
        self.decoder = decoder(dim)

    def posterior(self, s_tilde: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean and log-variance of q(z | s~)."""
        h = self.encoder(s_tilde)
        return self.mu(h), self.logvar(h)

    def forward(self, s: torch.Tensor) -> torch.Tensor:
        return self.decoder(self.posterior(s)[0])

    @staticmethod
    def kl(mu: torch.Tensor, logvar: torch.Tensor) -> torch.Tensor:
        """KL(N(mu, e^logvar) || N(0, I)) per row."""
        return -0.5 * (1 + logvar - mu**2 - logvar.exp()).sum(-1)

    def objective(self, s_tilde: torch.Tensor, s: torch.Tensor) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        mu, logvar = self.posterior(s_tilde)
        z = mu + (0.5 * logvar).exp() * torch.randn_like(mu)
        recon = squared_error(self.decoder(z), s).mean()
        kl = self.kl(mu, logvar).mean()
        return recon + self.beta * kl, {"recon": recon.detach(), "kl": kl.detach()}

    def extra_repr(self) -> str:
        return f"dim={self.dim}, beta={self.beta}"


DENOISERS: dict[str, type[Denoiser]] = {"ae": AE, "vae": VAE}


def make_denoiser(kind: str, dim: int, **options) -> Denoiser:
    """A fresh denoiser of kind 'ae' or 'vae'."""
    if kind not in DENOISERS:
        raise UsageError(f"unknown denoiser kind {kind!r}; valid: {', '.join(DENOISERS)}")
    return DENOISERS[kind](dim, **options)
