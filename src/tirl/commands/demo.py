"""`tirl demo`: the main job — the shipped agents of InvertedPendulum-v5 and Hopper-v5 under all five attacks.

Copies the shipped agents (agents/<env>/<method>/, each trained by `tirl train`; the commands are in
agents/build.sh and each agent's provenance.json) to --out, evaluates SAC, SAC-TIRL-BDR, SAC-TIRL-VQ and
SAC-TIRL-AED / -VAED (where the SAC agent ships that denoiser) under Random, Action Diff, Min Q, Robust
Sarsa and PA-AD at each environment's paper eps, gray-box and white-box, and under worst-of (white-box
only), on paired episodes (the RS critics and PA-AD directors ship with the agents, so nothing is trained),
in one process per core, writes report.md and report.png to --out and prints the tables. The Hopper
attackers were trained at a quarter of their default budget: their columns say so ("RS (budget 0.25)").
"""

from __future__ import annotations

import argparse
import dataclasses
import multiprocessing
import shutil
import sys
from concurrent import futures
from pathlib import Path
from typing import TYPE_CHECKING

from tirl.checkpoint import atomic_write
from tirl.commands.grid import usable_cores
from tirl.errors import UsageError

if TYPE_CHECKING:  # the CLI imports torch-free; evaluation loads when the command runs
    from tirl.evaluation import EvalSettings, MethodSummary, RunEvaluation

ENVS = ("InvertedPendulum-v5", "Hopper-v5")
METHODS = ("sac", "bdr", "vq")  # shipped runs; SAC-TIRL-AED / -VAED are the sac run with its denoisers
ATTACKER_BUDGET = {"InvertedPendulum-v5": 1.0, "Hopper-v5": 0.25}  # what the shipped attackers were trained with
# seconds one run's evaluation took in `tirl demo` on the standard machine: the longest jobs start first
RUN_SECONDS = {"InvertedPendulum-v5": 50, "Hopper-v5": 80}
BEYOND = ("worst-of",)  # beyond the paper, white-box only: a column of the white-box tables


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="attack the shipped InvertedPendulum and Hopper agents, write the report")
    p.add_argument("--agents", type=Path, default=Path("agents"), help="the shipped agents (default: agents/)")
    p.add_argument("--out", type=Path, default=Path("runs/demo"), help="where the report and evaluations go")
    p.add_argument("--episodes", type=int, default=5, help="paired evaluation episodes per arm")
    p.add_argument("--envs", default=",".join(ENVS), help=f"comma-separated, from {', '.join(ENVS)}")
    p.add_argument("--workers", type=int, default=usable_cores(),
                   help="evaluation processes, one torch thread each (default: one per core)")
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


def evaluate_all(runs: list[Path], settings: EvalSettings) -> list[RunEvaluation]:
    """Per run, the paper's attacks under settings' threat models and BEYOND white-box, as one evaluation."""
    import torch

    from tirl.evaluation import evaluate

    torch.set_num_threads(1)
    paper = evaluate(runs, settings, progress)
    beyond = evaluate(runs, dataclasses.replace(settings, attacks=BEYOND, threats=("white",)), progress)
    return [dataclasses.replace(p, arms=p.arms + b.arms) for p, b in zip(paper, beyond)]


def evaluate_jobs(jobs: list[tuple[list[Path], EvalSettings]], workers: int) -> list[list[RunEvaluation]]:
    """evaluate_all of each job, in `workers` processes (one torch thread each), in the jobs' order. An arm's
    episodes are seeded alone, so the numbers do not depend on the process that plays them."""
    if workers == 1:
        return [evaluate_all(*job) for job in jobs]
    with futures.ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as pool:
        return list(pool.map(evaluate_all, *zip(*jobs)))


def table_columns(summaries: list[MethodSummary]) -> list[str]:
    """Every column the summaries hold in the paper's order, a learned attack at a reduced budget
    ("robust-sarsa@0.25") in its attack's place."""
    from tirl.evaluation import column_attack
    from tirl.table import ORDER

    present = {c for s in summaries for c in s.scores} - {"attack-average"}
    base = {c: column_attack(c) for c in present}
    return sorted(present, key=lambda c: (ORDER.index(base[c]) if base[c] in ORDER else len(ORDER), c))


def cmd_demo(args: argparse.Namespace) -> int:
    from tirl.attacks import PAPER_ATTACKS
    from tirl.denoiser import fitted
    from tirl.evaluation import EvalSettings, aggregate
    from tirl.plots import attack_bars, files_only
    from tirl.table import summary_tables

    envs = [e.strip() for e in args.envs.split(",") if e.strip()]
    unknown = sorted(set(envs) - set(ENVS))
    if unknown:
        raise UsageError(f"no shipped agents for {', '.join(unknown)}; valid: {', '.join(ENVS)}")
    if args.workers < 1:
        raise UsageError(f"--workers must be >= 1, got {args.workers}")
    jobs, cost = [], []  # per environment: its three runs, then SAC with each denoiser shipped with it
    for env_id in envs:
        runs = {m: working_copy(args.agents, args.out, env_id, m) for m in METHODS}
        settings = EvalSettings(attacks=tuple(PAPER_ATTACKS), threats=("gray", "white"), episodes=args.episodes,
                                budget=ATTACKER_BUDGET[env_id])
        denoised = [([runs["sac"]], dataclasses.replace(settings, defense=d)) for d in fitted(runs["sac"])]
        for job in [(list(runs.values()), settings), *denoised]:
            jobs.append(job)
            cost.append(len(job[0]) * RUN_SECONDS[env_id])
    longest_first = sorted(range(len(jobs)), key=lambda i: -cost[i])  # so the workers finish close together
    done = dict(zip(longest_first, evaluate_jobs([jobs[i] for i in longest_first], args.workers)))
    summaries = aggregate([e for i in range(len(jobs)) for e in done[i]])
    tables = summary_tables(summaries, table_columns(summaries))
    heading = f"# tirl demo: shipped agents, {args.episodes} paired episodes per arm\n\n"
    atomic_write(args.out / "report.md", lambda f: f.write((heading + tables + "\n").encode()))
    files_only()
    attack_bars(summaries, args.out / "report.png")
    print(tables)
    print(f"\nreport: {args.out / 'report.md'}, {args.out / 'report.png'}", file=sys.stderr)
    return 0
