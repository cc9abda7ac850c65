"""The worst-of judges side by side on one agent's paired episodes: the critics (worst-of), and the look-ahead
with its agent left unattacked after the judged action (worst-of-lookahead) or attacked by the protocol's Min Q
after it (worst-of-rollout).

For each judge it prints the mean return with its 95% CI (scipy.stats.bootstrap over the episodes), the mean
episode length, the return per step and how many episodes ran to the time limit: a judge that makes the agent
live longer than clean play (a slowed-down hopper falls later) shows up in the lengths, not only in the return.
Every arm runs through `tirl.evaluate` on the same episode seeds, on a scratch copy (agents/ stays untouched):

    OMP_NUM_THREADS=1 .venv/bin/python bench/lookahead_judges.py agents/Hopper-v5/sac --episodes 5
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
from pathlib import Path

import numpy as np
import torch
from scipy.stats import bootstrap

import tirl
from tirl.envs import make_env
from tirl.presets import preset
from tirl.run import load_agent

JUDGES = ("worst-of", "worst-of-lookahead", "worst-of-rollout")


def arms(run: Path, judges: list[str], episodes: int, eps: float) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Arm -> (returns, lengths) of clean play and of each judge, on the same episodes."""
    (evaluation,) = tirl.evaluate(run, attacks=judges, eps=eps, threat="white", episodes=episodes,
                                  cache=False).evaluations
    return {arm.attack: (np.array(arm.returns), np.array(arm.lengths))
            for arm in [evaluation.natural, *evaluation.arms]}


def ci(returns: np.ndarray) -> str:
    """Mean and 95% percentile-bootstrap CI."""
    if len(returns) < 2:
        return f"{returns.mean():.1f}"
    low, high = bootstrap((returns,), np.mean, confidence_level=0.95, n_resamples=2000, method="percentile",
                          random_state=0).confidence_interval
    return f"{returns.mean():.1f} [{low:.1f}, {high:.1f}]"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("run", type=Path, help="a shipped agent (agents/<env>/<method>) or a run directory")
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--eps", type=float, help="default: the environment preset's attack eps")
    p.add_argument("--judges", nargs="+", choices=JUDGES, default=list(JUDGES))
    args = p.parse_args()
    torch.set_num_threads(1)
    _, _, config = load_agent(args.run)
    eps = args.eps if args.eps is not None else preset(config.env_id).attack_eps
    limit = make_env(config.env_id).spec.max_episode_steps
    with tempfile.TemporaryDirectory() as scratch:
        copy = Path(shutil.copytree(args.run, Path(scratch) / args.run.name, ignore=shutil.ignore_patterns("evals")))
        results = arms(copy, args.judges, args.episodes, eps)
    print(f"{args.run} ({config.env_id}, eps {eps:g}, white-box, {args.episodes} paired episodes)\n")
    print("| arm | return (95% CI) | episode length | return per step | episodes to the time limit |")
    print("|---|---|---|---|---|")
    for label, (returns, lengths) in results.items():
        print(f"| {label} | {ci(returns)} | {lengths.mean():.0f} | {returns.sum() / lengths.sum():.3f} "
              f"| {(lengths == limit).sum()} of {len(lengths)} |")


if __name__ == "__main__":
    main()
