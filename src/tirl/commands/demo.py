"""`tirl demo`: the main job, end to end on InvertedPendulum-v5 in a few minutes.

Trains SAC and SAC-TIRL-BDR until they balance (resuming any earlier demo run), then evaluates
both under Random, Action Diff and Min Q at the paper's eps, gray-box and white-box, and prints
the paper-style table.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

DEMO_ATTACKS = ("random", "action-diff", "min-q")
DEFENSES = ("none", "bdr")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="train and attack small InvertedPendulum agents, print the table")
    p.add_argument("--out", type=Path, default=Path("runs/demo"), help="where the demo runs live")
    p.add_argument("--episodes", type=int, default=10, help="evaluation episodes per arm")
    p.set_defaults(func=cmd_demo)


def train_until_balanced(out: Path, defense: str) -> Path:
    """A run that reached the learning threshold (resumed if an earlier demo stopped half-way)."""
    from tirl import train
    from tirl.run import RunDir, TrainConfig

    path = out / f"InvertedPendulum-v5-{defense}"
    if RunDir(path).exists():
        trainer = train.resume(path, progress=True)
    else:
        config = TrainConfig(env_id="InvertedPendulum-v5", defense=defense, steps=30_000, warmup_steps=1_000,
                             eval_every=2_500, checkpoint_every=2_500)
        trainer = train.start(config, path, progress=True)
    if trainer.best_eval < 950 and trainer.step < trainer.config.steps:
        trainer.train(stop_at_return=950)
    return path


def cmd_demo(args: argparse.Namespace) -> int:
    import torch

    from tirl.evaluate import EvalSettings, aggregate, evaluate
    from tirl.table import summary_tables

    torch.set_num_threads(2)
    runs = [train_until_balanced(args.out, d) for d in DEFENSES]
    torch.set_num_threads(1)
    settings = EvalSettings(attacks=DEMO_ATTACKS, threats=("gray", "white"), episodes=args.episodes)
    summaries = aggregate(evaluate(runs, settings, log=lambda line: print(line, file=sys.stderr)))
    print(summary_tables(summaries))
    return 0
