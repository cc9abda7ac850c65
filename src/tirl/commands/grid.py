"""`tirl grid run|status GRID.yaml [--block NAME] [--seeds 4-5] [--set KEY.PATH=VALUE]`: run an experiment grid
(resumable), or show where it stands; the options pick blocks of the file and override keys in each."""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

DEFAULT_DB = Path("tirl.db")
DEFAULT_ROOT = Path("runs/grid")


def usable_cores() -> int:
    """The cores this process may run on (its affinity mask where the OS has one, not the host's count)."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("grid", help="run an experiment grid (training + evaluation jobs) or show its status")
    actions = p.add_subparsers(dest="action", required=True)
    run = actions.add_parser("run", help="run every job not yet done (re-run to resume after a crash)")
    run.add_argument("grid", type=Path, metavar="GRID.yaml")
    add_overrides(run)
    run.add_argument("--workers", type=int, default=usable_cores(),
                     help="jobs at once (processes, or Ray CPUs; default: one per core, as the grid's single-thread "
                          "jobs in separate processes beat one process on every core, BENCHMARKS.md row 26.5)")
    run.add_argument("--backend", default="local", help="local (process pool) or ray")
    run.add_argument("--ray-address", help="join this Ray cluster (default: start a local Ray)")
    run.add_argument("--db", type=Path, default=DEFAULT_DB, help=f"results database (default: ./{DEFAULT_DB})")
    run.add_argument("--root", type=Path, default=DEFAULT_ROOT,
                     help=f"run directories go under ROOT/<grid name>/ (default: {DEFAULT_ROOT})")
    run.add_argument("--retrain-lost", action="store_true",
                     help="train again under ROOT (from scratch, or from a checkpoint a cut-off retraining left there) "
                          "every finished run whose directory is gone and whose stored results this plan all "
                          "makes, and redo its cells (the old ones are kept in the database as superseded); a run "
                          "with other blocks' results is kept as it is")
    run.set_defaults(func=cmd_run)
    status = actions.add_parser("status", help="done, running, failed (with the error) and pending jobs")
    status.add_argument("grid", type=Path, metavar="GRID.yaml")
    add_overrides(status)
    status.add_argument("--db", type=Path, default=DEFAULT_DB)
    status.add_argument("--root", type=Path, default=DEFAULT_ROOT)
    status.set_defaults(func=cmd_status)


def add_overrides(p: argparse.ArgumentParser) -> None:
    p.add_argument("--block", action="append", metavar="NAME",
                   help="run only this block of the file (repeatable, or NAME,NAME; default: every block)")
    p.add_argument("--seeds", metavar="SEEDS", help="the seeds in every block, e.g. 4-5 or 1,3,5")
    p.add_argument("--set", action="append", default=[], metavar="KEY.PATH=VALUE", dest="sets",
                   help="set a key in every block, the value read as YAML (repeatable), e.g. train.norm_freeze=never")


def plan_of(args: argparse.Namespace):
    """The grid file expanded with the command line's blocks, seeds and settings."""
    from tirl.experiments.grid import expand, parse_seeds, parse_set

    only = [name for names in args.block for name in names.split(",")] if args.block else None
    seeds = parse_seeds(args.seeds) if args.seeds is not None else None
    return expand(args.grid, args.root, seeds, [parse_set(text) for text in args.sets], only)


def log(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def cmd_run(args: argparse.Namespace) -> int:
    from tirl.experiments.scheduler import run_plan

    plan = plan_of(args)
    t0 = time.perf_counter()
    counts = run_plan(plan, args.db, args.workers, args.backend, args.ray_address, log, args.retrain_lost)
    print(f"grid {plan.name}: {len(plan.jobs)} jobs: {counts['done']} run, {counts['skipped']} already done, "
          f"{counts['failed']} failed, {counts['blocked']} blocked by a failure ({time.perf_counter() - t0:.1f} s)")
    return 1 if counts["failed"] or counts["blocked"] else 0


def cmd_status(args: argparse.Namespace) -> int:
    from tirl.experiments.scheduler import status_lines
    from tirl.experiments.store import Store

    plan = plan_of(args)
    store = Store(args.db) if args.db.exists() else None
    print("\n".join(status_lines(plan, store)))
    return 0
