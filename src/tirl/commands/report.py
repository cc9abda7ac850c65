"""`tirl report`: the summary, the paper's tables (md, LaTeX, JSON or CSV), the cost table and plots, from the
results database."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("report", help="summary, paper-style tables, cost table and plots from the results database")
    p.add_argument("--db", type=Path, default=Path("tirl.db"), help="results database (default: ./tirl.db)")
    p.add_argument("--env", action="append", help="only this environment (repeatable; default: all)")
    p.add_argument("--seed", type=int, action="append",
                   help="only runs of this seed (repeatable; default: all), for seed-matched comparisons")
    p.add_argument("--format", default="md", help="md, latex, json or csv (every table, one cell per line)")
    p.add_argument("--summary", action="store_true",
                   help="only the summary: one line per environment and method at the paper's eps")
    p.add_argument("--paper", action="store_true", help="quote the paper's table under each of ours where it has one")
    p.add_argument("--out", type=Path, help="also write report.<format> and PNG plots into this directory")
    p.set_defaults(func=cmd_report)


def cmd_report(args: argparse.Namespace) -> int:
    from tirl.errors import UsageError
    from tirl.experiments.store import open_existing
    from tirl.report import FORMATS, load_results, render, write_report

    if args.format not in FORMATS:
        raise UsageError(f"unknown --format {args.format!r}; valid: {', '.join(FORMATS)}")
    results = load_results(open_existing(args.db), args.env, args.seed)
    text = render(results, args.format, args.paper, args.summary)
    if args.out is not None:
        from tirl.plots import files_only

        files_only()
        for path in write_report(results, text, args.format, args.out):
            print(f"wrote {path}", file=sys.stderr)
    print(text, end="")
    return 0
