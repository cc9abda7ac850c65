"""`tirl certify`: how often a BDR/VQ agent's action provably cannot change along its clean trajectories
(tirl.certificates). The result is also written to --out DIR/<run name>/certificates/, by default into the
run you trained or a per-user cache for an exported or read-only agent (tirl.run.output_dir)."""

from __future__ import annotations

import argparse
import json
import math
import sys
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
    p.add_argument("--out", type=Path, metavar="DIR",
                   help="write the result to DIR/<run name>/certificates/ (default: the run itself, or a per-user "
                        "cache for an exported or read-only agent such as agents/...)")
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


def result_path(out: Path, result: dict[str, Any], seed: int, max_steps: int | None) -> Path:
    """OUT/certificates/eps<E>-episodes<N>-seed<S>[-max<M>].json: one file per certified setting."""
    cap = "" if max_steps is None else f"-max{max_steps}"
    return out / "certificates" / f"eps{result['eps']:g}-episodes{result['episodes']}-seed{seed}{cap}.json"


def cmd_certify(args: argparse.Namespace) -> int:
    import torch

    from tirl.api import output_dirs
    from tirl.certificates import certify_run
    from tirl.checkpoint import write_json
    from tirl.run import output_dir

    validate(args)
    torch.set_num_threads(args.threads)
    result = certify_run(args.run, args.eps, args.episodes, args.seed, args.max_steps)
    out = output_dirs([args.run], args.out)[0] if args.out is not None else output_dir(args.run)
    path = result_path(out, result, args.seed, args.max_steps)
    write_json(path, result)
    print(json.dumps(result, indent=2) if args.json else render(result))
    print(f"wrote {path}", file=sys.stderr)
    return 0
