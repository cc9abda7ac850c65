"""Robust Sarsa (RS; Zhang et al. 2020): Min Q with a robust Q^pi learned from the victim's own play.

`prepare` follows the SA-DDPG protocol, reduced to a CPU budget:
1. data: `data_steps` transitions of the fixed deterministic victim tanh(mu(T(s))) plus SA-DDPG's
   Ornstein-Uhlenbeck exploration noise (sigma 0.2, theta 0.15, dt 0.01), collected once, no attack;
   the slow noise drift makes a robust victim fail now and then, which is what Q has to learn;
2. critics: one fresh 256-256 ReLU Q network per (reg, action eps) of `grid`, all trained at once as
   one ensemble, by SARSA TD learning of the noise-free policy: MSE to
   r + gamma (1 - terminated) Q_targ(s', pi(s')) (time-limit ends bootstrap), plus the robustness
   regularizer reg * max_{a~ in B_inf(a, eps_a)} (Q(s, a~) - Q(s, a))^2 with a~ found by a k-step PGD
   on the action (`reg_steps`, SA-DDPG's attack-based variant; the inner maximum, the "gap", is logged
   per critic). eps_a is 0 for the first third of the updates, ramps linearly over the second and is
   full in the last (the SA-DDPG schedule); Adam, soft target updates;
3. selection: each critic attacks `select_episodes` episodes (seeds disjoint from evaluation) and the
   one with the lowest mean return is kept: the strongest-of-N of the SA-PPO scan. A diverged critic
   (non-finite weights or attack states) gets a NaN return and is never kept.
Critics depend only on the victim and the training settings (the inner PGD's included), so they are
cached once per victim checkpoint and settings; the selection also depends on eps, threat and PGD
settings and is cached per those.

Attack: PGD (the usual options steps/step_size/random_start/restarts/keep_best) minimizing
Q_RS(s, tanh(mu(s~))) with Q at the clean s, mu through T in white-box and bypassing it in gray-box.

Defaults (`SarsaConfig`): 30k transitions, 4,000 updates of batch 128 (lr 1e-3, tau 0.05), 7 critics,
5 selection episodes, a 5-step inner PGD. Measured with the earlier one-step inner PGD on
InvertedPendulum-v5, 2 shared CPU cores, 1 torch thread: 3.4 min in all (data 4 s, the 7 critics about
2 min, the selection about 70 s when no critic breaks the victim, as every episode then lasts 1000
steps; on a busy machine several times that); the 5-step PGD adds four gradient steps to each of the
last two thirds of the updates, so the critics take longer.
Deviations from the reference: the action regularizer's inner maximum is found by a 5-step PGD
(SA-DDPG's attack-based variant; its main variant bounds it by IBP/CROWN); one buffer shared by all
critics; 4,000 updates at tau 0.05 and batch 128 instead of 30,000 at tau 0.01 and batch 64 (200
target backups against 300, and less stable: an unregularized critic can diverge, and the selection
then passes it over); 7 critics instead of 30.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from tirl.agent.networks import EnsembleMLP
from tirl.attacks.base import Attack, AttackContext, Victim
from tirl.attacks.pgd import PGDConfig, pgd_maximize
from tirl.attacks.rollout import Transitions, cache_file, pgd_settings, run_episodes, seeded, victim_digest
from tirl.checkpoint import load_torch, save_torch
from tirl.errors import UsageError

# (regularizer weight, action eps): plain Sarsa plus a 3 x 2 grid from the SA-PPO/SA-DDPG scan.
GRID = ((0.0, 0.0), (0.3, 0.02), (0.3, 0.1), (0.3, 0.3), (10.0, 0.02), (10.0, 0.1), (10.0, 0.3))
DATA_SEED, SELECT_SEED = 20_000_000, 30_000_000  # episode seeds disjoint from evaluation's 12345 + i
ROUND = 10  # episodes collected in lockstep per data round


@dataclass(frozen=True)
class SarsaConfig:
    """RS training hyperparameters; data_steps and updates are multiplied by the context budget.

    updates x tau (200) is the number of Bellman backups the target network makes, enough for
    gamma = 0.99 (horizon 100); SA-DDPG runs 30k updates at tau 0.01 and batch 64.
    """

    data_steps: int = 30_000
    updates: int = 4_000
    batch_size: int = 128
    lr: float = 1e-3
    gamma: float = 0.99
    tau: float = 0.05
    action_noise: float = 0.2
    grid: tuple[tuple[float, float], ...] = GRID
    reg_steps: int = 5
    hidden: tuple[int, ...] = (256, 256)
    select_episodes: int = 5

    def __post_init__(self) -> None:
        object.__setattr__(self, "grid", tuple((float(r), float(e)) for r, e in self.grid))
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        if not self.grid or any(r < 0 or e < 0 for r, e in self.grid):
            raise UsageError(f"robust-sarsa grid needs (reg >= 0, action eps >= 0) pairs, got {self.grid}")
        if min(self.data_steps, self.updates, self.batch_size, self.reg_steps, self.select_episodes) < 1:
            raise UsageError("robust-sarsa data_steps, updates, batch_size, reg_steps and select_episodes must be >= 1")


class SarsaCritics(nn.Module):
    """K independent Q(s, a) networks on concat(s, a), run as one ensemble: (B, D), (B, A) -> (K, B)."""

    def __init__(self, k: int, obs_dim: int, act_dim: int, hidden: tuple[int, ...]):
        super().__init__()
        self.k, self.obs_dim, self.act_dim, self.hidden = k, obs_dim, act_dim, hidden
        self.net = EnsembleMLP(k, obs_dim + act_dim, 1, hidden)

    def forward(self, s: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        """Q of every member; s, a are shared (B, .) or per member (K, B, .)."""
        x = torch.cat([s, a], dim=-1)
        if x.dim() == 2:
            x = x.expand(self.k, -1, -1)
        return self.net(x)[..., 0]

    def member(self, i: int) -> "SarsaCritics":
        """Critic i alone, as a one-member ensemble (a copy, on the same device)."""
        one = SarsaCritics(1, self.obs_dim, self.act_dim, self.hidden).to(next(self.parameters()).device)
        one.load_state_dict({name: w[i:i + 1].clone() for name, w in self.state_dict().items()})
        return one.requires_grad_(False)


def td_loss(critics: SarsaCritics, data: Transitions, a2: torch.Tensor, gamma: float) -> torch.Tensor:
    """Mean squared one-step SARSA error of each member on data, bootstrapping on itself: (K,)."""
    with torch.no_grad():
        y = data.r + gamma * (1.0 - data.terminated) * critics(data.s2, a2)
        return ((critics(data.s, data.a) - y) ** 2).mean(-1)


def regularizer_pgd(steps: int) -> PGDConfig:
    """The inner PGD of the regularizer on u in [-1, 1]^A: `steps` sign steps of 2 / steps from a uniform
    start, keeping each row's best iterate. The steps add up to the box's width, so from any start they
    reach its vertices, where a locally linear Q changes most."""
    return PGDConfig(steps=steps, step_size=2.0 / steps, keep_best=True)


def action_penalty(critics: SarsaCritics, s: torch.Tensor, a: torch.Tensor, action_eps: torch.Tensor,
                   pgd: PGDConfig) -> torch.Tensor:
    """Per member, mean over the batch of max_{a~ in B(a, eps_k)} (Q_k(s, a~) - Q_k(s, a))^2: (K,).

    PGD runs on u in [-1, 1]^A with a~ = clip(a + eps_k u), so one call serves every member's eps.
    """
    k, (b, n) = critics.k, a.shape
    q = critics(s, a)
    scale = action_eps[:, None, None]

    def perturbed(u: torch.Tensor) -> torch.Tensor:
        return (a + scale * u.view(k, b, n)).clamp(-1.0, 1.0)

    def gap(u: torch.Tensor) -> torch.Tensor:
        return ((critics(s.expand(k, -1, -1), perturbed(u)) - q.detach()) ** 2).reshape(-1)

    u = pgd_maximize(gap, torch.zeros(k * b, n, device=s.device), 1.0, pgd)
    return ((critics(s.expand(k, -1, -1), perturbed(u)) - q) ** 2).mean(-1)


def ramp(update: int, total: int) -> float:
    """The SA-DDPG eps schedule: 0 for the first third, linear over the second, 1 in the last."""
    return float(np.clip(3.0 * update / max(total, 1) - 1.0, 0.0, 1.0))


def train_critics(data: Transitions, a2: torch.Tensor, config: SarsaConfig, updates: int, generator: torch.Generator,
                  progress: bool = False) -> tuple[SarsaCritics, dict[str, torch.Tensor]]:
    """Fit one fresh critic per grid point by regularized SARSA on the victim's transitions.

    Also a per-critic log: the mean TD loss and regularizer gap (the inner maximum) over the updates at
    full eps_a (the last third), each (K,)."""
    device = data.s.device
    critics = SarsaCritics(len(config.grid), data.s.shape[1], data.a.shape[1], config.hidden).to(device)
    target = copy.deepcopy(critics).requires_grad_(False)
    optimizer = torch.optim.Adam(critics.parameters(), lr=config.lr)
    reg, eps_a = (torch.tensor(col, device=device) for col in zip(*config.grid))
    pgd, sums, logged = regularizer_pgd(config.reg_steps), torch.zeros(2, critics.k, device=device), 0
    bar = tqdm(range(updates), disable=None if progress else True, unit="update", dynamic_ncols=True,
               desc="robust-sarsa critics")
    for t in bar:
        i = torch.randint(len(data), (config.batch_size,), generator=generator).to(device)
        with torch.no_grad():
            y = data.r[i] + config.gamma * (1.0 - data.terminated[i]) * target(data.s2[i], a2[i])
        td, scale = ((critics(data.s[i], data.a[i]) - y) ** 2).mean(-1), ramp(t, updates)
        penalty = action_penalty(critics, data.s[i], data.a[i], eps_a * scale, pgd) if scale else torch.zeros_like(td)
        optimizer.zero_grad(set_to_none=True)
        (td + reg * penalty).sum().backward()
        optimizer.step()
        with torch.no_grad():
            torch._foreach_lerp_(list(target.parameters()), list(critics.parameters()), config.tau)
        if scale == 1.0:
            sums, logged = sums + torch.stack([td, penalty]).detach(), logged + 1
            bar.set_postfix(td=f"{sums[0].mean() / logged:.3g}", gap=f"{sums[1].mean() / logged:.3g}", refresh=False)
    bar.close()
    td_mean, gap_mean = sums / logged if logged else torch.full_like(sums, math.nan)
    return critics.requires_grad_(False), {"td": td_mean, "gap": gap_mean}


def collect(victim: Victim, context: AttackContext, config: SarsaConfig, steps: int,
            generator: torch.Generator) -> Transitions:
    """At least `steps` transitions of the victim's own noisy play, in rounds of lockstep episodes."""
    envs = [context.make_env() for _ in range(ROUND)]
    parts: list[Transitions] = []
    while sum(len(p) for p in parts) < steps:
        seeds = [DATA_SEED + 100_000 * context.seed + ROUND * len(parts) + j for j in range(ROUND)]
        rollout = run_episodes(victim, context, seeds, action_noise=config.action_noise,
                               record=True, generator=generator, envs=envs)
        parts.append(rollout.transitions)
    for env in envs:
        env.close()
    return Transitions.cat(parts)


def min_q_states(victim: Victim, critic: SarsaCritics, s: torch.Tensor, eps: float, pgd: PGDConfig,
                 generator: torch.Generator | None = None) -> torch.Tensor:
    """PGD in the eps-ball minimizing Q_RS(s, tanh(mu(s~))) (Q at the clean s)."""
    return pgd_maximize(lambda x: -critic(s, torch.tanh(victim.mean(x)[0]))[0], s, eps, pgd, generator)


class Diverged(ArithmeticError):
    """A critic gave a non-finite value or attack state during the selection episodes."""


class RobustSarsa(Attack):
    """Min Q with the strongest of a grid of robust Sarsa critics of the victim's policy."""

    name = "robust-sarsa"

    def __init__(self, eps: float, *, steps: int = 10, step_size: float | None = None, random_start: bool = True,
                 restarts: int = 0, keep_best: bool = False, seed: int | None = None,
                 data_steps: int = SarsaConfig.data_steps, updates: int = SarsaConfig.updates,
                 batch_size: int = SarsaConfig.batch_size, lr: float = SarsaConfig.lr, gamma: float = SarsaConfig.gamma,
                 tau: float = SarsaConfig.tau, action_noise: float = SarsaConfig.action_noise,
                 grid: Sequence[Sequence[float]] = GRID, reg_steps: int = SarsaConfig.reg_steps,
                 hidden: Sequence[int] = SarsaConfig.hidden, select_episodes: int = SarsaConfig.select_episodes,
                 progress: bool = True):
        super().__init__(eps)
        self.progress = bool(progress)  # a progress bar on stderr while the critics train (only on a terminal)
        self.pgd = pgd_settings(steps, step_size, random_start, restarts, keep_best)
        self.generator = seeded(seed)
        self.config = SarsaConfig(data_steps=int(data_steps), updates=int(updates), batch_size=int(batch_size),
                                  lr=float(lr), gamma=float(gamma), tau=float(tau), action_noise=float(action_noise),
                                  grid=grid, reg_steps=int(reg_steps), hidden=hidden,
                                  select_episodes=int(select_episodes))
        self.critic: SarsaCritics | None = None
        self.selection: dict[str, Any] = {}

    def prepare(self, victim: Victim, context: AttackContext) -> None:
        """Train (or load) the critics of this victim, then pick (or load) the strongest for this eps.

        The choice file holds the chosen critic itself, so a victim prepared once needs only that
        file (the shipped demo agents carry no full critic ensembles)."""
        key = self._critics_key(victim, context)
        path = self._choice_file(victim, context, key)
        state = load_torch(path) if path is not None and path.exists() else {}
        if "critic" in state:
            critic = SarsaCritics(1, context.normalizer.dim, victim.actor.act_dim, self.config.hidden).to(victim.device)
            critic.load_state_dict(state["critic"])
            self.critic = critic.requires_grad_(False)
        else:
            critics, log = self._critics(victim, context, key)
            index, returns = self._select(victim, critics, context)
            self.critic = critics.member(index)
            state = {"index": torch.tensor(index), "returns": returns, **log}
            if path is not None:
                save_torch(path, {**state, "critic": self.critic.state_dict()})
        index = int(state["index"])
        self.selection = {"index": index, "grid": self.config.grid[index], "returns": state["returns"].tolist(),
                          "td": state["td"].tolist(), "gap": state["gap"].tolist()}

    def cache_files(self, victim: Victim, context: AttackContext) -> list[Path]:
        """The choice file (it holds the chosen critic; the full ensemble is only for training)."""
        path = self._choice_file(victim, context, self._critics_key(victim, context))
        return [] if path is None else [path]

    def _choice_file(self, victim: Victim, context: AttackContext, key: dict[str, Any]) -> Path | None:
        """Where the critic chosen for this eps and threat model is cached (None: caching off)."""
        return cache_file(context, "robust-sarsa-choice", {**key, "eps": self.eps, "threat": victim.threat,
                                                            "pgd": dataclasses.asdict(self.pgd)})

    def _critics_key(self, victim: Victim, context: AttackContext) -> dict[str, Any]:
        """What the critics depend on: the victim, env, seed and training budget and settings."""
        cfg = self.config
        steps, updates = max(1, round(cfg.data_steps * context.budget)), max(1, round(cfg.updates * context.budget))
        return {"victim": victim_digest(victim, context.normalizer), "env": context.env_id, "seed": context.seed,
                "data_steps": steps, "updates": updates, "config": dataclasses.asdict(cfg),
                "regularizer_pgd": dataclasses.asdict(regularizer_pgd(cfg.reg_steps))}

    def _critics(self, victim: Victim, context: AttackContext,
                 key: dict[str, Any]) -> tuple[SarsaCritics, dict[str, torch.Tensor]]:
        """The trained critics of this victim and their training log (from the cache when there)."""
        cfg = self.config
        critics = SarsaCritics(len(cfg.grid), context.normalizer.dim, victim.actor.act_dim, cfg.hidden)
        critics = critics.to(victim.device)
        path = cache_file(context, "robust-sarsa-critics", key)
        if path is not None and path.exists():
            state = load_torch(path)
            critics.load_state_dict(state["critics"])
            return critics.requires_grad_(False), {"td": state["td"], "gap": state["gap"]}
        generator = torch.Generator().manual_seed(context.seed)
        data = collect(victim, context, cfg, key["data_steps"], generator)
        with torch.random.fork_rng():
            torch.manual_seed(context.seed)
            critics, log = train_critics(data, victim.act(data.s2), cfg, key["updates"], generator, self.progress)
        if path is not None:
            save_torch(path, {"critics": critics.state_dict(), **log})
        return critics, log

    def _select(self, victim: Victim, critics: SarsaCritics, context: AttackContext) -> tuple[int, torch.Tensor]:
        """Index of the critic whose attack gives the lowest mean return, and every critic's mean return
        (NaN for a diverged critic, which is never chosen)."""
        seeds = [SELECT_SEED + 100_000 * context.seed + j for j in range(self.config.select_episodes)]
        generator = torch.Generator().manual_seed(context.seed)
        returns = torch.tensor([self._attacked_return(victim, critics.member(i), context, seeds, generator)
                                for i in range(critics.k)], dtype=torch.float64)
        if returns.isnan().all():
            raise RuntimeError(f"every robust-sarsa critic diverged (grid {self.config.grid}); "
                               "retrain them with a smaller lr or more regularization")
        return int(returns.nan_to_num(torch.inf).argmin()), returns

    def _attacked_return(self, victim: Victim, critic: SarsaCritics, context: AttackContext, seeds: list[int],
                         generator: torch.Generator) -> float:
        """Mean return of the victim under the attack with this critic; NaN when the critic has diverged."""
        if not all(bool(w.isfinite().all()) for w in critic.state_dict().values()):
            return math.nan

        def perturb(s: torch.Tensor) -> torch.Tensor:
            s_adv = min_q_states(victim, critic, s, self.eps, self.pgd, generator)
            if not (bool(s_adv.isfinite().all()) and bool(critic(s, victim.act(s_adv)).isfinite().all())):
                raise Diverged
            return s_adv

        try:
            return float(run_episodes(victim, context, seeds, perturb=perturb).returns.mean())
        except Diverged:
            return math.nan

    def perturb(self, victim: Victim, s: torch.Tensor) -> torch.Tensor:
        if self.critic is None:
            raise UsageError("robust-sarsa needs prepare(victim, context) before it can attack")
        return min_q_states(victim, self.critic, s, self.eps, self.pgd, self.generator)
