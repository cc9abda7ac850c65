"""`tirl denoiser train`: fit a TIRL-AED / TIRL-VAED denoiser to a trained run's replay buffer."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from tirl.denoiser import DEFAULT_EPOCHS, REFRESH_EVERY, TRAIN_ATTACKS
from tirl.transforms.denoise import DENOISERS, VAE_BETA


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("denoiser", help="autoencoder-styled denoisers (TIRL-AED, TIRL-VAED)")
    actions = p.add_subparsers(dest="action", required=True)
    t = actions.add_parser("train", help="train a denoiser from a run's replay buffer (no env interaction)")
    t.add_argument("run", type=Path, help="run directory of an agent trained with --defense none")
    t.add_argument("--kind", default="ae", help=f"one of {', '.join(DENOISERS)}")
    t.add_argument("--eps", type=float, help="perturbation radius (default: the paper's denoiser eps)")
    t.add_argument("--attack", default="min-q",
                   help=f"one of {', '.join(TRAIN_ATTACKS)} (paper: min-q; official code: action-diff)")
    t.add_argument("--clean-fraction", type=float, default=0.0,
                   help="fraction of states kept unperturbed (paper: 0; official code: 0.5, which with Min Q "
                        "kept InvertedPendulum's natural return where 0 lost it, RESULTS.md)")
    t.add_argument("--epochs", type=int, default=DEFAULT_EPOCHS)
    t.add_argument("--refresh-every", type=int, default=REFRESH_EVERY,
                   help="epochs between regenerations of the perturbed set")
    t.add_argument("--batch-size", type=int, default=512)
    t.add_argument("--attack-batch", type=int, default=4096, help="states per attack call")
    t.add_argument("--max-states", type=int, help="uniform subsample of the replay states (default: all)")
    t.add_argument("--beta", type=float, default=VAE_BETA, help="VAE KL weight")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--out", type=Path, help="denoiser file (default: RUN/denoisers/<kind>.pt)")
    t.add_argument("--threads", type=int, default=2, help="torch intra-op threads")
    t.add_argument("--no-progress", action="store_true")
    t.set_defaults(func=cmd_train)


def cmd_train(args: argparse.Namespace) -> int:
    import torch

    from tirl.denoiser import DenoiserConfig, train_denoiser

    torch.set_num_threads(args.threads)
    config = DenoiserConfig(kind=args.kind, eps=args.eps, attack=args.attack, clean_fraction=args.clean_fraction,
                            epochs=args.epochs, refresh_every=args.refresh_every, batch_size=args.batch_size,
                            attack_batch=args.attack_batch, max_states=args.max_states, beta=args.beta,
                            seed=args.seed)
    config.validate()
    result = train_denoiser(args.run, config, out=args.out, progress=not args.no_progress)
    print(json.dumps({"denoiser": str(result.path), **result.metrics}))
    return 0
