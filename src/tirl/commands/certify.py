"""`tirl certify`: how often a BDR/VQ agent's action provably cannot change along its clean trajectories
(tirl.certificates)."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

from tirl.errors import UsageError
from tirl.train import EVAL_SEED


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("certify", help="certified-step fraction and certified radii of a BDR/VQ agent, clean episodes")
    p.add_argument("run", type=Path, metavar="RUN", help="a run directory")
    p.add_argument("--eps", type=float, help="l_inf budget in std units (default: the environment preset's)")
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--seed", type=int, default=EVAL_SEED, help="episode i uses seed + i")
    p.add_argument("--max-steps", type=int, help="cap on episode length (default: the environment's)")
    p.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(func=cmd_certify)


def validate(args: argparse.Namespace) -> None:
    if args.eps is not None and not 0 <= args.eps < math.inf:
        raise UsageError(f"--eps must be a finite number >= 0, got {args.eps}")
    if args.episodes < 1:
        raise UsageError(f"--episodes must be >= 1, got {args.episodes}")
    if args.max_steps is not None and args.max_steps < 1:
        raise UsageError(f"--max-steps must be >= 1, got {args.max_steps}")


def render(result: dict[str, Any]) -> str:
    head = f"{Path(result['run']).name} ({result['env_id']}, T = {result['defense']}), eps = {result['eps']:g}"
    if result["certified"] is None:
        return f"{head}\ncertified steps: n/a (T = {result['defense']} has no certificate; certifiable: bdr, vq)"
    quantiles = "  ".join(f"q{float(q):g} {v:.4g}" for q, v in result["radius"]["quantiles"].items())
    return (f"{head}, {result['episodes']} episodes, {result['steps']} steps\n"
            f"certified steps: {result['certified']:.1%} ({result['certified_steps']} / {result['steps']})\n"
            f"largest certified eps per state: {quantiles}  mean {result['radius']['mean']:.4g}")


def cmd_certify(args: argparse.Namespace) -> int:
    import torch

    from tirl.certificates import certify_run

    validate(args)
    torch.set_num_threads(args.threads)
    result = certify_run(args.run, args.eps, args.episodes, args.seed, args.max_steps)
    print(json.dumps(result, indent=2) if args.json else render(result))
    return 0
