"""What produced a result: package versions and the git revision of the tirl source, recorded with every result."""

from __future__ import annotations

import functools
import platform
import subprocess
from importlib import metadata
from pathlib import Path
from typing import Any

PACKAGES = ("tirl", "torch", "gymnasium", "mujoco", "numpy", "stable-baselines3")


def version(package: str) -> str | None:
    try:
        return metadata.version(package)
    except metadata.PackageNotFoundError:
        return None


def git_revision() -> str | None:
    """HEAD of the repository tirl is imported from, '+dirty' with uncommitted changes; None outside git."""
    root = Path(__file__).resolve().parents[2]
    try:
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True,
                              timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=10, check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return head + ("+dirty" if dirty else "")


@functools.cache
def provenance() -> dict[str, Any]:
    """Python, platform, package versions and git revision (computed once per process)."""
    return {"python": platform.python_version(), "platform": platform.platform(),
            "packages": {p: version(p) for p in PACKAGES}, "git": git_revision()}
