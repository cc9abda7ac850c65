"""The `tirl` command line. Bad input prints one line `tirl: error: ...` and exits with code 2."""

from __future__ import annotations

import argparse
import os
import sys

from tirl.commands import certify, demo, denoiser, evaluate, export, grid, report, sb3, train
from tirl.errors import UsageError

COMMANDS = (train, evaluate, certify, denoiser, export, grid, report, sb3, demo)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="tirl", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    for command in COMMANDS:
        command.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except UsageError as e:
        print(f"tirl: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("tirl: interrupted; the last checkpoint is kept", file=sys.stderr)
        return 130
    except BrokenPipeError:  # the reader went away (`tirl grid status ... | head`): stop quietly, as SIGPIPE would
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no second error when Python flushes
        return 141


if __name__ == "__main__":
    sys.exit(main())
