"""How far eps moves each observation dimension: a run's normalizer std beside the spread of its own play.

eps is in the normalizer's std units. A run whose statistics froze at the end of warm-up (tirl's default)
measures eps against the random warm-up's spread; the official code's statistics never freeze, so they
also hold every state of training (a run trained with norm_freeze=never shows that frame as its own std;
the play's spread below is what it would tend to if only the trained agent's states counted). This
prints, per dimension, the run's std, the std of the states its agent visits in clean deterministic
episodes (floored at the same 0.1), and the raw-unit eps of each frame; a ratio above 1 means the run's
eps is a larger perturbation than it would be in its play's frame.

    .venv/bin/python bench/eps_frame.py agents/InvertedPendulum-v5/sac --episodes 5
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from tirl.certificates import clean_states
from tirl.evaluation import episode_seeds
from tirl.presets import preset
from tirl.run import load_agent


def frames(run: Path, episodes: int, eps: float | None) -> list[str]:
    """Markdown rows: dimension, the run's std, its play's std, the two raw-unit eps and their ratio."""
    agent, normalizer, config = load_agent(run)
    eps = preset(config.env_id).attack_eps if eps is None else eps
    states = torch.cat(list(clean_states(agent, normalizer, config.env_id, episode_seeds(episodes),
                                         None, config.action_range)))
    play = np.maximum(normalizer.unnormalize(states.numpy()).std(axis=0), normalizer.std_floor)
    rows = [f"{run} ({config.env_id}, {config.steps} steps, norm_freeze={config.norm_freeze}, eps {eps:g}, "
            f"{len(states)} states)", "", "| dim | run std | play std | run eps (raw) | play eps (raw) | ratio |",
            "|---|---|---|---|---|---|"]
    for d, (ours, theirs) in enumerate(zip(normalizer.std, play)):
        rows.append(f"| {d} | {ours:.3g} | {theirs:.3g} | {eps * ours:.3g} | {eps * theirs:.3g} | {ours / theirs:.2f} |")
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", type=Path, nargs="+")
    parser.add_argument("--episodes", type=int, default=5)
    parser.add_argument("--eps", type=float, help="default: each environment's preset attack eps")
    args = parser.parse_args()
    torch.set_num_threads(1)
    for run in args.runs:
        print("\n".join(frames(run, args.episodes, args.eps)) + "\n")


if __name__ == "__main__":
    main()
