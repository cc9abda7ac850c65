"""`tirl demo`: the main job — the shipped agents of InvertedPendulum-v5 and Hopper-v5 under all five attacks.

Copies the shipped agents (agents/<env>/<method>/, each trained by `tirl train`; the commands are in
agents/README.md and each agent's provenance.json) to --out, evaluates SAC, SAC-TIRL-BDR,
SAC-TIRL-VQ and SAC-TIRL-AED under Random, Action Diff, Min Q, Robust Sarsa and PA-AD at each
environment's paper eps, gray-box and white-box, on paired episodes (the RS critics and PA-AD
directors ship with the agents, so nothing is trained), writes report.md and report.png to --out and
prints the tables.
"""

from __future__ import annotations

import argparse
import dataclasses
import shutil
import sys
from pathlib import Path

from tirl.checkpoint import atomic_write
from tirl.errors import UsageError

ENVS = ("InvertedPendulum-v5", "Hopper-v5")
METHODS = ("sac", "bdr", "vq")  # shipped runs; SAC-TIRL-AED is the sac run with its AE denoiser
ATTACKER_BUDGET = {"InvertedPendulum-v5": 1.0, "Hopper-v5": 0.25}  # what the shipped attackers were trained with


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="attack the shipped InvertedPendulum and Hopper agents, write the report")
    p.add_argument("--agents", type=Path, default=Path("agents"), help="the shipped agents (default: agents/)")
    p.add_argument("--out", type=Path, default=Path("runs/demo"), help="where the report and evaluations go")
    p.add_argument("--episodes", type=int, default=5, help="paired evaluation episodes per arm")
    p.add_argument("--envs", default=",".join(ENVS), help=f"comma-separated, from {', '.join(ENVS)}")
    p.set_defaults(func=cmd_demo)


def working_copy(agents: Path, out: Path, env_id: str, method: str) -> Path:
    """out/<env>/<method>: a copy of the shipped agent, so evaluations never write into agents/."""
    src, dest = agents / env_id / method, out / env_id / method
    if not (src / "config.json").exists():
        raise UsageError(f"no shipped agent at {src}; valid: a directory made by `tirl export`")
    if not dest.exists():
        shutil.copytree(src, dest)
    return dest


def progress(line: str) -> None:
    print(line, file=sys.stderr)


def cmd_demo(args: argparse.Namespace) -> int:
    import torch

    from tirl.attacks import PAPER_ATTACKS
    from tirl.evaluate import EvalSettings, aggregate, evaluate
    from tirl.plots import attack_bars
    from tirl.table import summary_tables

    envs = [e.strip() for e in args.envs.split(",") if e.strip()]
    unknown = sorted(set(envs) - set(ENVS))
    if unknown:
        raise UsageError(f"no shipped agents for {', '.join(unknown)}; valid: {', '.join(ENVS)}")
    torch.set_num_threads(1)
    evaluations = []
    for env_id in envs:
        runs = {m: working_copy(args.agents, args.out, env_id, m) for m in METHODS}
        settings = EvalSettings(attacks=tuple(PAPER_ATTACKS), threats=("gray", "white"), episodes=args.episodes,
                                budget=ATTACKER_BUDGET[env_id])
        evaluations += evaluate(list(runs.values()), settings, progress)
        evaluations += evaluate([runs["sac"]], dataclasses.replace(settings, defense="aed"), progress)
    summaries = aggregate(evaluations)
    tables = summary_tables(summaries)
    heading = f"# tirl demo: shipped agents, {args.episodes} paired episodes per arm\n\n"
    atomic_write(args.out / "report.md", lambda f: f.write((heading + tables + "\n").encode()))
    attack_bars(summaries, args.out / "report.png")
    print(tables)
    print(f"\nreport: {args.out / 'report.md'}, {args.out / 'report.png'}", file=sys.stderr)
    return 0
