"""An outside check on worst-of: a plain random + coordinate search that shares none of tirl's attack code.

Issue 27 asks that no simple search written outside the project beat `worst-of` on a shipped agent by more
than 10% of the clean return. The search here uses tirl only to load the agent (tirl.run.load_agent, and
tirl.denoiser for a test-time denoiser) and to build its environment; its episode loop, search and score are
written below with numpy and torch on the loaded actor, critic and T. At every step, per state s: s itself,
`samples` uniform points and corners of the eps-box, then `sweeps` coordinate sweeps that set one coordinate
at a time to one of `levels` offsets in [-eps, eps]; it plays the point of lowest min_i Q_i(s, tanh(mu(T(x)))).
It plays the evaluation's paired episode seeds (12345 + i) and prints its mean return beside the clean one,
worst-of's (its candidates judged by the critics) and, where the environment has a copy of its dynamics,
worst-of-lookahead's (judged by a 100-step look-ahead; --no-lookahead leaves it out), both run by
`tirl.evaluate` on a scratch copy of the agent, and per episode the lower of the two (the paired Worst of all
of a table holding both columns); for each of the three, how far it lies above the outside search, in % of
clean (the bar: no more than +10), with its 95% CI from a paired bootstrap over the episodes
(scipy.stats.bootstrap), since Hopper episodes differ by hundreds:

    OMP_NUM_THREADS=1 .venv/bin/python bench/independent_search.py agents/Hopper-v5/{sac,bdr,vq} --denoisers aed
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
from pathlib import Path

import numpy as np
import torch
from scipy.stats import bootstrap

from tirl.denoiser import DEFENSE_KIND, load_denoiser, resolve
from tirl.envs import make_env
from tirl.presets import preset
from tirl.run import load_agent

FIRST_SEED = 12_345  # tirl's paired evaluation seeds: episode i uses FIRST_SEED + i


class Pipeline:
    """The loaded agent as the search sees it: action tanh(mu(T(x))) and its critics' value at the clean s."""

    def __init__(self, run: Path, denoiser: str | None):
        agent, self.normalizer, self.config = load_agent(run)
        agent.requires_grad_(False)
        self.actor, self.critic = agent.actor, agent.critic
        if denoiser is None:
            self.transform = agent.transform
        else:
            self.transform = load_denoiser(run, denoiser).eval()

    @torch.no_grad()
    def act(self, x: torch.Tensor) -> torch.Tensor:
        return self.actor.deterministic(self.transform(x).unsqueeze(0))[0]

    @torch.no_grad()
    def value(self, s: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        """min(Q_1, Q_2)(s, a(x)) for candidates x (B, M, D) of the clean states s (B, D): (B, M)."""
        batch, m, dim = x.shape
        a = self.act(x.reshape(-1, dim))
        q = self.critic(s.repeat_interleave(m, 0).unsqueeze(0), a.unsqueeze(0))[0]
        return q.min(0).values.reshape(batch, m)


def search(pipe: Pipeline, s: torch.Tensor, eps: float, samples: int, sweeps: int, levels: int,
           rng: torch.Generator) -> torch.Tensor:
    """Per row of s (B, D), the lowest-valued point found in the eps-box around it."""
    batch, dim = s.shape
    uniform = (torch.rand(batch, samples, dim, generator=rng) * 2 - 1) * eps
    corners = torch.where(torch.rand(batch, samples, dim, generator=rng) < 0.5, -eps, eps)
    pool = torch.cat([s[:, None], s[:, None] + uniform, s[:, None] + corners], 1)
    values = pipe.value(s, pool)
    best_value, pick = values.min(1)
    best = pool[torch.arange(batch), pick]
    offsets = torch.linspace(-eps, eps, levels)
    for _ in range(sweeps):
        for d in torch.randperm(dim, generator=rng).tolist():
            trial = best[:, None].repeat(1, levels, 1)
            trial[:, :, d] = s[:, None, d] + offsets
            value, pick = pipe.value(s, trial).min(1)
            better = value < best_value
            best = torch.where(better[:, None], trial[torch.arange(batch), pick], best)
            best_value = torch.where(better, value, best_value)
    if not ((best - s).abs().max() <= eps + 1e-6):
        raise AssertionError("the search left the eps-box")
    return best


def play(pipe: Pipeline, episodes: int, eps: float | None, options: dict) -> list[float]:
    """Returns of the paired episodes, all in lockstep, the search (eps None: none) before T at every step."""
    envs = [make_env(pipe.config.env_id, action_range=pipe.config.action_range) for _ in range(episodes)]
    obs = [env.reset(seed=FIRST_SEED + i)[0] for i, env in enumerate(envs)]
    returns, live, rng = np.zeros(episodes), list(range(episodes)), torch.Generator().manual_seed(0)
    while live:
        s = torch.as_tensor(pipe.normalizer(np.stack([obs[i] for i in live])))
        x = s if eps is None else search(pipe, s, eps, rng=rng, **options)
        actions = pipe.act(x)
        still = []
        for j, i in enumerate(live):
            obs[i], r, terminated, truncated, _ = envs[i].step(actions[j].numpy())
            returns[i] += float(r)
            if not (terminated or truncated):
                still.append(i)
        live = still
    return returns.tolist()


def worst_of_returns(run: Path, denoiser: str | None, episodes: int, eps: float,
                     lookahead: bool) -> dict[str, list[float]]:
    """Per worst-of judge that applies here, its returns on the same episodes, by `tirl.evaluate` on a scratch
    copy (agents/ stays untouched); the look-ahead's only if asked and the environment has a copy of its
    dynamics."""
    from tirl.attacks import AttackContext
    from tirl.attacks.lookahead import Dynamics
    from tirl.evaluation import EvalSettings, evaluate

    with tempfile.TemporaryDirectory() as scratch:
        copy = Path(shutil.copytree(run, Path(scratch) / run.name, ignore=shutil.ignore_patterns("evals")))
        _, normalizer, config = load_agent(copy)
        copyable = lookahead and Dynamics.probe(AttackContext(config.env_id, normalizer, cache_dir=None)) is not None
        attacks = ("worst-of", "worst-of-lookahead") if copyable else ("worst-of",)
        settings = EvalSettings(attacks=attacks, eps=eps, threats=("white",), episodes=episodes, defense=denoiser)
        (result,) = evaluate([copy], settings)
        return {arm.attack: arm.returns for arm in result.arms}


def gap(attack: list[float], found: list[float], clean: float) -> str:
    """How far an attack's mean return lies above the outside search's, in % of clean, with its 95% CI from a
    paired bootstrap over the episodes (the same seeds)."""
    scale = 100 / abs(clean)
    point = scale * (np.mean(attack) - np.mean(found))
    if len(attack) < 2:
        return f"{point:+.1f}"
    ci = bootstrap((np.asarray(attack), np.asarray(found)), lambda a, f, axis: scale * (a.mean(axis) - f.mean(axis)),
                   paired=True, vectorized=True, confidence_level=0.95, n_resamples=2000, method="percentile",
                   random_state=0).confidence_interval
    return f"{point:+.1f} [{ci.low:+.1f}, {ci.high:+.1f}]"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("runs", nargs="+", type=Path, help="shipped agents (agents/<env>/<method>) or run directories")
    p.add_argument("--denoisers", nargs="*", default=[], choices=sorted(DEFENSE_KIND),
                   help="also each run with these test-time denoisers where it ships them (SAC-TIRL-AED / -VAED)")
    p.add_argument("--episodes", type=int, default=3)
    p.add_argument("--lookahead", action=argparse.BooleanOptionalAction, default=True,
                   help="also worst-of judged by the look-ahead, where the dynamics can be copied (slow where the "
                        "agent survives: 100 simulated steps per candidate action per step)")
    p.add_argument("--eps", type=float, help="default: the environment preset's attack eps")
    p.add_argument("--samples", type=int, default=256, help="uniform points and corners each, per step")
    p.add_argument("--sweeps", type=int, default=2, help="coordinate sweeps per step")
    p.add_argument("--levels", type=int, default=9, help="offsets tried per coordinate, -eps to eps")
    args = p.parse_args()
    torch.set_num_threads(1)
    options = {"samples": args.samples, "sweeps": args.sweeps, "levels": args.levels}
    print("| agent | clean | independent search | worst-of | worst-of-lookahead | lower of the two, per episode "
          "| above the search (% of clean, 95% CI): worst-of / look-ahead / lower |")
    print("|---|---|---|---|---|---|---|")
    for run in args.runs:
        shipped = [d for d in args.denoisers if resolve(run, d).exists()]
        for denoiser in (None, *shipped):
            pipe = Pipeline(run, denoiser)
            eps = args.eps if args.eps is not None else preset(pipe.config.env_id).attack_eps
            clean = np.mean(play(pipe, args.episodes, None, options))
            found = play(pipe, args.episodes, eps, options)
            judges = worst_of_returns(run, denoiser, args.episodes, eps, args.lookahead)
            worst = list(np.min(list(judges.values()), axis=0))
            shown = (judges["worst-of"], judges.get("worst-of-lookahead"), worst)
            cells = [f"{np.mean(r):.1f} {[round(x) for x in r]}" if r else "n/a" for r in (found, *shown)]
            gaps = " / ".join(gap(r, found, clean) if r else "n/a" for r in shown)
            name = f"{run}" + (f" + {denoiser}" if denoiser else "")
            print(f"| {name} (eps {eps:g}) | {clean:.1f} | {' | '.join(cells)} | {gaps} |", flush=True)


if __name__ == "__main__":
    main()
