"""`tirl certify`: how often a BDR/VQ agent's action provably cannot change along its clean trajectories
(tirl.certificates), or with --smoothing SIGMA a lower bound on the smoothed policy's expected return under any
attack of the budget (tirl.smoothing). The result is also written to --out DIR/<run name>/certificates/, by
default into the run you trained or a per-user cache for an exported or read-only agent (tirl.run.output_dir)."""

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
    p.add_argument("--smoothing", type=float, metavar="SIGMA",
                   help="certify the return of the policy smoothed by N(0, SIGMA^2 I) noise on the standardized "
                        "state (std units) instead of the steps of the base policy")
    p.add_argument("--alpha", type=float, help="with --smoothing: the certificate holds with confidence "
                                               "1 - ALPHA (default 0.05)")
    p.add_argument("--device", default="cpu", help="cpu (the default: results alike on every machine), cuda or "
                                                  "auto: where the agent and its certificates run (tirl.device)")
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
    if args.smoothing is not None and not 0 < args.smoothing < math.inf:
        raise UsageError(f"--smoothing must be a finite sigma > 0 (std units), got {args.smoothing}")
    if args.alpha is not None and args.smoothing is None:
        raise UsageError("--alpha is the confidence of a smoothed certificate; give --smoothing SIGMA too")
    if args.alpha is not None and not 0 < args.alpha < 1:
        raise UsageError(f"--alpha must be in (0, 1), got {args.alpha}")


def render(result: dict[str, Any]) -> str:
    head = f"{Path(result['run']).name} ({result['env_id']}, T = {result['defense']}), eps = {result['eps']:g}"
    if result["certified"] is None:
        return f"{head}\ncertified steps: n/a (T = {result['defense']} has no certificate; certifiable: bdr, vq)"
    quantiles = "  ".join(f"q{float(q):g} {v:.4g}" for q, v in result["radius"]["quantiles"].items())
    return (f"{head}, {result['episodes']} episodes, {result['steps']} steps\n"
            f"certified steps: {result['certified']:.1%} ({result['certified_steps']} / {result['steps']})\n"
            f"largest certified eps per state: {quantiles}  mean {result['radius']['mean']:.4g}")


def render_smoothed(result: dict[str, Any]) -> str:
    """The smoothed policy's clean mean and a table of eps, total l2 budget B and certified return."""
    floor = "known per-step reward bound x H" if result["floor_known"] else "smallest observed return: NOT a guarantee"
    rows = "\n".join(f"{row['eps']:>8.4g}  {row['budget']:>8.4g}  {row['certified_return']:>10.1f}"
                     for row in result["table"])
    return (f"{Path(result['run']).name} ({result['env_id']}, T = {result['defense']}), smoothed by "
            f"N(0, {result['sigma']:g}^2 I), {result['episodes']} episodes, H = {result['horizon']}, "
            f"d = {result['dim']}\n"
            f"smoothed policy's mean clean return: {result['mean']:.1f}\n"
            f"certified return of the smoothed policy at confidence {1 - result['alpha']:.0%} (DKW margin "
            f"{result['dkw_margin']:.3f}, return floor {result['return_floor']:g}: {floor}; B = eps sqrt(d H)):\n"
            f"{'eps':>8}  {'B':>8}  {'certified':>10}\n{rows}")


def result_path(out: Path, result: dict[str, Any], seed: int, max_steps: int | None) -> Path:
    """OUT/certificates/[smoothing<SIGMA>-alpha<A>-]eps<E>-episodes<N>-seed<S>[-max<M>].json: one file per
    certified setting."""
    cap = "" if max_steps is None else f"-max{max_steps}"
    smoothed = f"smoothing{result['sigma']:g}-alpha{result['alpha']:g}-" if "sigma" in result else ""
    return out / "certificates" / f"{smoothed}eps{result['eps']:g}-episodes{result['episodes']}-seed{seed}{cap}.json"


def cmd_certify(args: argparse.Namespace) -> int:
    import torch

    from tirl.api import output_dirs
    from tirl.certificates import certify_run
    from tirl.checkpoint import write_json
    from tirl.device import resolve_device
    from tirl.run import output_dir
    from tirl.smoothing import certify_smoothed

    validate(args)
    torch.set_num_threads(args.threads)
    device = resolve_device(args.device)
    if args.smoothing is None:
        result = certify_run(args.run, args.eps, args.episodes, args.seed, args.max_steps, device)
    else:
        alpha = 0.05 if args.alpha is None else args.alpha
        result = certify_smoothed(args.run, args.smoothing, alpha, args.eps, args.episodes, args.seed, args.max_steps,
                                  device)
    out = output_dirs([args.run], args.out)[0] if args.out is not None else output_dir(args.run)
    path = result_path(out, result, args.seed, args.max_steps)
    write_json(path, result)
    shown = render(result) if args.smoothing is None else render_smoothed(result)
    print(json.dumps(result, indent=2) if args.json else shown)
    print(f"wrote {path}", file=sys.stderr)
    return 0
