"""`tirl grid run|status GRID.yaml`: run an experiment grid (resumable), or show where it stands."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

DEFAULT_DB = Path("tirl.db")
DEFAULT_ROOT = Path("runs/grid")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("grid", help="run an experiment grid (training + evaluation jobs) or show its status")
    actions = p.add_subparsers(dest="action", required=True)
    run = actions.add_parser("run", help="run every job not yet done (re-run to resume after a crash)")
    run.add_argument("grid", type=Path, metavar="GRID.yaml")
    run.add_argument("--workers", type=int, default=1, help="jobs at once (processes, or Ray CPUs)")
    run.add_argument("--backend", default="local", help="local (process pool) or ray")
    run.add_argument("--ray-address", help="join this Ray cluster (default: start a local Ray)")
    run.add_argument("--db", type=Path, default=DEFAULT_DB, help=f"results database (default: ./{DEFAULT_DB})")
    run.add_argument("--root", type=Path, default=DEFAULT_ROOT,
                     help=f"run directories go under ROOT/<grid name>/ (default: {DEFAULT_ROOT})")
    run.set_defaults(func=cmd_run)
    status = actions.add_parser("status", help="done, running, failed (with the error) and pending jobs")
    status.add_argument("grid", type=Path, metavar="GRID.yaml")
    status.add_argument("--db", type=Path, default=DEFAULT_DB)
    status.add_argument("--root", type=Path, default=DEFAULT_ROOT)
    status.set_defaults(func=cmd_status)


def log(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def cmd_run(args: argparse.Namespace) -> int:
    from tirl.errors import UsageError
    from tirl.experiments.backends import BACKENDS, make_backend
    from tirl.experiments.grid import expand, run_grid
    from tirl.experiments.store import Store

    if args.backend not in BACKENDS:
        raise UsageError(f"unknown --backend {args.backend!r}; valid: {', '.join(BACKENDS)}")
    plan = expand(args.grid, args.root)
    store = Store(args.db)
    backend = make_backend(args.backend, args.workers, args.ray_address)
    t0 = time.perf_counter()
    try:
        counts = run_grid(plan, store, backend, log)
    finally:
        backend.close()
    print(f"grid {plan.name}: {len(plan.jobs)} jobs: {counts['done']} run, {counts['skipped']} already done, "
          f"{counts['failed']} failed, {counts['blocked']} blocked by a failure ({time.perf_counter() - t0:.1f} s)")
    return 1 if counts["failed"] or counts["blocked"] else 0


def cmd_status(args: argparse.Namespace) -> int:
    from tirl.experiments.grid import expand, status_lines
    from tirl.experiments.store import Store

    plan = expand(args.grid, args.root)
    store = Store(args.db) if args.db.exists() else None
    print("\n".join(status_lines(plan, store)))
    return 0
