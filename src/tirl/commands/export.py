"""`tirl export`: an evaluation-only copy of a run (weights, normalizer, denoisers, cached attackers)."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("export", help="copy a run without optimizer state or replay buffer, for shipping")
    p.add_argument("run", type=Path, metavar="RUN")
    p.add_argument("dest", type=Path, metavar="DEST", help="new directory (must not exist or be empty)")
    p.add_argument("--attack-budget", type=float, metavar="B",
                   help="carry only the cached RS critics and PA-AD directors that `tirl evaluate RUN --threat both "
                        "--attack-budget B` loads, with the run's T and each of its denoisers (default: every one)")
    p.add_argument("--denoiser", action="append", default=[], metavar="NAME",
                   help="ship this fit (aed, vaed, or a variant such as 'aed[clean_fraction=0.5]') as the export's "
                        "aed / vaed; repeatable (default: every denoiser file as it is)")
    p.set_defaults(func=cmd_export)


def cmd_export(args: argparse.Namespace) -> int:
    from tirl.export import export_run

    dest = export_run(args.run, args.dest, args.attack_budget, args.denoiser)
    size = sum(f.stat().st_size for f in dest.rglob("*") if f.is_file())
    print(f"{dest}: {size / 1e6:.1f} MB")
    return 0
