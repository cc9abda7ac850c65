"""`tirl evaluate`: returns of trained runs under the paper's attacks, batched and paired, as a table.

Each run's arm files go to --out DIR/<run name>/evals/, or by default into the run for a run you trained
and into a per-user cache for an exported (shipped) or read-only agent (tirl.run.output_dir): evaluating
agents/ leaves the checkout unchanged."""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path

from tirl.attacks import ATTACKS, PAPER_ATTACKS
from tirl.attacks.base import THREATS
from tirl.errors import UsageError
from tirl.transforms import SPEC_SYNTAX
from tirl.train import EVAL_SEED

LARGE_EPS = 3.0  # std units: standardized states mostly lie within +-3


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("evaluate", help="evaluate runs under state attacks (gray/white-box), paired episodes")
    p.add_argument("runs", nargs="+", type=Path, metavar="RUN", help="run directories (seeds of one or more methods)")
    p.add_argument("--attacks", default=",".join(PAPER_ATTACKS),
                   help=f"comma-separated, from {', '.join(ATTACKS)} (default: the paper's five; natural is "
                        "always included; the adaptive searches and worst-of are white-box only)")
    p.add_argument("--eps", type=float, help="l_inf budget in std units (default: the environment preset)")
    p.add_argument("--threat", default="gray", help="gray, white or both (default: gray)")
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--defense", help="test-time T instead of the agent's own: a denoiser (aed, vaed or a PATH), "
                                     f"or {SPEC_SYNTAX} (bdr:0.1:floor is the official evaluation scripts' T)")
    p.add_argument("--seed", type=int, default=EVAL_SEED, help="episode i uses seed + i; also seeds the attacks")
    p.add_argument("--pgd-steps", type=int, help="PGD iterations (default 10)")
    p.add_argument("--step-size", type=float, help="PGD step size (default eps/steps; the paper's eta is 0.1)")
    p.add_argument("--restarts", type=int, help="extra random restarts, best kept per state (default 0)")
    p.add_argument("--keep-best", action="store_true", help="keep each state's best PGD iterate, not the last")
    p.add_argument("--pre-squash", action="store_true", help="objective on the pre-squash mean mu, not tanh(mu)")
    p.add_argument("--no-random-start", action="store_true",
                   help="start PGD at s (the paper) instead of U(s +- eps); Action Diff then has "
                        "no gradient where T(s~) = T(s)")
    p.add_argument("--attack-budget", type=float, default=1.0,
                   help="multiplies the learned attackers' (RS, PA-AD) default training budget")
    p.add_argument("--max-steps", type=int, help="cap on episode length (default: the environment's)")
    p.add_argument("--threads", type=int, default=1,
                   help="torch intra-op threads (1 is fastest for batches of a few dozen states)")
    p.add_argument("--device", default="cpu", help="cpu (the default: results alike on every machine), cuda or "
                                                  "auto: where the agent and its attacks run (tirl.device)")
    p.add_argument("--json", action="store_true", help="print the aggregated numbers as JSON instead of tables")
    p.add_argument("--out", type=Path, metavar="DIR",
                   help="write each run's arm files to DIR/<run name>/ (default: the run itself, or a per-user "
                        "cache for an exported or read-only agent such as agents/...)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars while attackers train")
    p.set_defaults(func=cmd_evaluate)


def pgd_options(args: argparse.Namespace) -> dict:
    """The attack options the user set explicitly (unset ones keep each attack's defaults)."""
    options = {"steps": args.pgd_steps, "step_size": args.step_size, "restarts": args.restarts}
    options = {k: v for k, v in options.items() if v is not None}
    flags = {"keep_best": args.keep_best, "pre_squash": args.pre_squash}
    options.update({k: True for k, v in flags.items() if v})
    if args.no_random_start:
        options["random_start"] = False
    return options


def threats(text: str) -> tuple[str, ...]:
    if text == "both":
        return THREATS
    if text not in THREATS:
        raise UsageError(f"unknown --threat {text!r}; valid: gray, white, both")
    return (text,)


def attack_names(text: str) -> tuple[str, ...]:
    """Comma-separated names, deduplicated, in order; 'natural' is implied and dropped."""
    names = [n.strip() for n in text.split(",") if n.strip() and n.strip() != "natural"]
    return tuple(dict.fromkeys(names))


def cmd_evaluate(args: argparse.Namespace) -> int:
    import torch

    from tirl.api import evaluate_agents, load, output_dirs
    from tirl.evaluation import EvalSettings, validate
    from tirl.run import output_dir

    torch.set_num_threads(args.threads)
    if args.no_progress:
        os.environ["TQDM_DISABLE"] = "1"  # tqdm's own switch, read by every bar
    if args.eps is not None and LARGE_EPS < args.eps < math.inf:  # bad values are refused below
        print(f"tirl: warning: --eps {args.eps:g} is larger than {LARGE_EPS:g} std: the ball covers most of the "
              "standardized state range, so returns measure little beyond noise", file=sys.stderr)
    settings = EvalSettings(attacks=attack_names(args.attacks), eps=args.eps, threats=threats(args.threat),
                            episodes=args.episodes, seed=args.seed, defense=args.defense,
                            options=pgd_options(args), budget=args.attack_budget, max_steps=args.max_steps)
    validate(settings)
    agents = [load(run, settings.defense, args.device) for run in args.runs]  # all checked before any episode
    targets = output_dirs(args.runs, args.out) if args.out is not None else [output_dir(run) for run in args.runs]
    arms = [(name, threat) for name in settings.attacks for threat in settings.threats]
    results = evaluate_agents(agents, arms, settings, targets, log=lambda line: print(line, file=sys.stderr))
    print(json.dumps(results.to_json(), indent=2) if args.json else results.table())
    return 0
