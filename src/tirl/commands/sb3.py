"""`tirl sb3`: train Stable-Baselines3 agents with the TIRL plug-in, and import SB3 models as tirl runs."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from tirl.presets import PRESETS

ALGOS = ("sac", "td3", "ppo")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sb3", help="Stable-Baselines3: train with BDR/VQ on the actor input, or import a model")
    verbs = p.add_subparsers(dest="verb", required=True)
    t = verbs.add_parser("train", help="train an SB3 agent with TIRL's BDR or VQ (tirl.integrations.sb3)")
    t.add_argument("--algo", default="sac", choices=ALGOS)
    t.add_argument("--env", default="InvertedPendulum-v5", help=f"one of {', '.join(PRESETS)}")
    t.add_argument("--defense", default="vq", choices=("bdr", "vq"))
    t.add_argument("--bin-width", type=float, help="BDR bin width (default: paper preset)")
    t.add_argument("--codebook-size", type=int, help="VQ codebook size K (default: paper preset)")
    t.add_argument("--steps", type=int, default=20_000)
    t.add_argument("--learning-starts", type=int, help="SAC/TD3 random steps before updates (default: preset warm-up)")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--out", type=Path, required=True, help="directory for model.zip and vecnormalize.pkl")
    t.set_defaults(func=cmd_train)
    i = verbs.add_parser("import", help="make a tirl run directory from an SB3 SAC/TD3/PPO .zip, for tirl evaluate")
    i.add_argument("model", type=Path, metavar="MODEL.zip")
    i.add_argument("--env", required=True, help=f"one of {', '.join(PRESETS)}")
    i.add_argument("--vecnormalize", type=Path, metavar="FILE",
                   help="the model's VecNormalize .pkl (read without running its pickle); eps is in its std units")
    i.add_argument("--out", type=Path, required=True, help="new run directory")
    i.set_defaults(func=cmd_import)


def cmd_train(args: argparse.Namespace) -> int:
    from tirl.integrations.sb3 import train

    paths = train(args.algo, args.env, args.defense, args.out, steps=args.steps, bin_width=args.bin_width,
                  codebook_size=args.codebook_size, learning_starts=args.learning_starts, seed=args.seed)
    print(json.dumps({k: str(v) for k, v in paths.items()}))
    return 0


def cmd_import(args: argparse.Namespace) -> int:
    from tirl.integrations.sb3_import import import_model

    run = import_model(args.model, args.env, args.out, args.vecnormalize)
    print(json.dumps({"run": str(run.path)}))
    return 0
