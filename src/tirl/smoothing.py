"""A certified expected return by policy smoothing (Kumar, Levine and Feizi, "Policy Smoothing for Provably
Robust Reinforcement Learning", ICLR 2022).

The smoothed policy acts on T(s + sigma z), z ~ N(0, I) drawn afresh at every step, s the standardized state
(std units, as eps). Their adaptive Neyman-Pearson lemma: for any f of the trajectory with values in [0, 1]
and any adversary whose perturbations delta_t (each chosen from everything before step t's noise) have total
l2 budget B = sqrt(sum_t ||delta_t||_2^2), E_adv[f] >= Phi(Phi^-1(E_clean[f]) - B / sigma). The bound:
1. f = 1[R >= r] gives S_adv(r) >= Phi(Phi^-1(S(r)) - B / sigma) for every threshold r, S(r) = P(R >= r).
2. With R >= a always (the return floor), E[R] = a + int_a^inf S(r) dr, so
   E_adv[R] >= a + int_a^inf Phi(Phi^-1(S(r)) - B / sigma) dr.
3. One-sided DKW (Dvoretzky-Kiefer-Wolfowitz with Massart's constant): over N i.i.d. clean episodes, with
   probability >= 1 - alpha, S(r) >= S_N(r) - m for every r at once, m = sqrt(ln(1 / alpha) / (2 N)) (valid
   for alpha <= 1/2; a larger alpha takes alpha = 1/2). Phi(Phi^-1(.) - c) is increasing, so S_N - m
   (clipped at 0) may replace S in step 2.
4. S_N is a step function: with the returns sorted, x_(0) = a, it is (N - k + 1) / N on (x_(k-1), x_(k)], so
   the integral is the finite sum over k of (x_(k) - x_(k-1)) Phi(Phi^-1((N - k + 1) / N - m) - B / sigma).
5. A per-step l_inf budget eps over at most H steps in d dimensions: ||delta_t||_2 <= sqrt(d) eps, so
   B <= eps sqrt(d H), H the episode cap.
Assumptions: the certificate is for the SMOOTHED policy, not the base one; episodes are i.i.d. (seeds
12345 + i as the evaluation, noise from one seeded generator); the floor a must bound every return under any
adversary: the per-step reward bound times H where known (REWARD_FLOOR), else the smallest observed return,
which is no guarantee (`floor_known` False says so).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Any, Sequence

import numpy as np
import torch
from scipy.stats import norm

from tirl.transforms import Transform

if TYPE_CHECKING:
    from tirl.evaluation import Subject

REWARD_FLOOR = {"InvertedPendulum-v5": 0.0}  # per-step reward lower bounds where the environment fixes one
EPS_FRACTIONS = (1.0, 0.1, 0.03, 0.01, 0.003, 0.001)  # the certified table's eps, as fractions of the asked eps


def dkw_margin(n: int, alpha: float) -> float:
    """m with P(sup_r S(r) - S_N(r) > m) <= alpha for N = n i.i.d. samples (one-sided DKW, Massart 1990)."""
    return math.sqrt(math.log(1 / min(alpha, 0.5)) / (2 * n))


def l2_budget(eps: float, dim: int, horizon: int) -> float:
    """B = eps sqrt(d H): the largest total l2 budget of H per-step l_inf perturbations of radius eps in R^d."""
    return eps * math.sqrt(dim * horizon)


def survival_bound(levels: Sequence[float], survival: Sequence[float], floor: float, budget: float,
                   sigma: float) -> float:
    """floor + sum_k (x_k - x_{k-1}) Phi(Phi^-1(p_k) - B / sigma), x_0 = floor: a lower bound on E_adv[R]
    when p_k <= P_clean(R >= r) for every r in (x_{k-1}, x_k] (levels ascending, all >= floor)."""
    x = np.asarray(levels, dtype=float)
    if x.size and x[0] < floor:
        raise ValueError(f"return floor {floor} is above the smallest level {x[0]}")
    widths = np.diff(np.concatenate([[floor], x]))
    p = np.clip(np.asarray(survival, dtype=float), 0.0, 1.0)
    return float(floor + np.sum(widths * norm.cdf(norm.ppf(p) - budget / sigma)))


def return_bound(returns: Sequence[float], budget: float, sigma: float, margin: float, floor: float) -> float:
    """The bound of step 2 with S replaced by the empirical survival of the returns lowered by margin."""
    x = np.sort(np.asarray(returns, dtype=float))
    n = len(x)
    return survival_bound(x, (n - np.arange(n)) / n - margin, floor, budget, sigma)


def certified_return(returns: Sequence[float], budget: float, sigma: float, alpha: float, floor: float) -> float:
    """A lower bound, at confidence 1 - alpha, on the smoothed policy's expected return under any adversary of
    total l2 budget B, from its clean smoothed returns (DKW band, then the adaptive Neyman-Pearson bound)."""
    return return_bound(returns, budget, sigma, dkw_margin(len(returns), alpha), floor)


def return_floor(env_id: str, horizon: int, returns: Sequence[float]) -> tuple[float, bool]:
    """(a, known): the per-step reward floor times H where known (min(r, rH) over episode lengths 1..H), else
    the smallest observed return (no guarantee under attack)."""
    if env_id in REWARD_FLOOR:
        r = REWARD_FLOOR[env_id]
        return min(r, r * horizon), True
    return float(min(returns)), False


class GaussianSmoothing(Transform):
    """T(s + sigma z), z ~ N(0, I) afresh per row and call from a seeded generator: the smoothed policy's input."""

    def __init__(self, base: Transform, sigma: float, generator: torch.Generator):
        super().__init__()
        self.base, self.sigma, self.generator = base, float(sigma), generator
        self.name = f"{base.name}+noise{sigma:g}"

    def forward(self, s: torch.Tensor) -> torch.Tensor:
        noise = torch.randn(s.shape, generator=self.generator, dtype=s.dtype).to(s.device)  # CPU draws on any device
        return self.base(s + self.sigma * noise)


def smoothed_subject(run: Path, sigma: float, episodes: int, seed: int, device: torch.device | None = None) -> Subject:
    """The evaluation's Subject for a run whose T is wrapped by GaussianSmoothing (noise seeded by seed)."""
    from tirl.evaluation import Subject, load_run

    agent, normalizer, config, transform = load_run(Path(run), None, device)
    smoothed = GaussianSmoothing(transform, sigma, torch.Generator().manual_seed(seed))
    return Subject.open(Path(run), (agent, normalizer, config, smoothed), episodes, seed)


def horizon(subject: Subject, max_steps: int | None) -> int:
    """H: the episode cap, the environment's time limit or max_steps if smaller."""
    limit = subject.envs[0].spec.max_episode_steps
    return min(limit, max_steps) if max_steps is not None else limit


def certify_smoothed(run: Path, sigma: float, alpha: float, eps: float | None, episodes: int, seed: int,
                     max_steps: int | None, device: torch.device | None = None) -> dict[str, Any]:
    """Clean smoothed episodes on the evaluation's seeds, and the certified return at eps and smaller eps."""
    from tirl.presets import preset

    with smoothed_subject(run, sigma, episodes, seed, device) as subject:
        returns = subject.natural(max_steps).returns
        dim, cap = int(np.prod(subject.envs[0].observation_space.shape)), horizon(subject, max_steps)
        env_id, defense = subject.env_id, subject.agent.transform.name
    eps = preset(env_id).attack_eps if eps is None else eps
    floor, known = return_floor(env_id, cap, returns)
    table = [{"eps": e, "budget": l2_budget(e, dim, cap),
              "certified_return": certified_return(returns, l2_budget(e, dim, cap), sigma, alpha, floor)}
             for e in (eps * f for f in EPS_FRACTIONS)]
    return {"run": str(run), "env_id": env_id, "defense": defense, "sigma": sigma, "alpha": alpha, "eps": eps,
            "episodes": episodes, "horizon": cap, "dim": dim, "returns": returns, "mean": float(np.mean(returns)),
            "return_floor": floor, "floor_known": known, "dkw_margin": dkw_margin(episodes, alpha),
            "budget": table[0]["budget"], "certified_return": table[0]["certified_return"], "table": table}
