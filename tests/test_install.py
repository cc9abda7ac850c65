"""The core install alone (`pip install .`, no extras) runs every paper feature from the command line.

A fresh virtual environment gets the package and its declared dependencies only (pip's cache and the
local wheel store make this a copy, not a download); then `tirl --help`, a short VQ training run, an
evaluation under attacks that need Stable-Baselines3 (PA-AD) and a certificate run in it.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
import venv
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[1]
PACKAGE = ("pyproject.toml", "README.md", "src")  # what `pip install .` builds from


def copy_package(dest: Path) -> Path:
    """The project's build inputs in dest, so the build writes nothing into the checkout."""
    dest.mkdir()
    for name in PACKAGE:
        source = ROOT / name
        if source.is_dir():
            shutil.copytree(source, dest / name, ignore=shutil.ignore_patterns("*.egg-info", "__pycache__"))
        else:
            shutil.copy2(source, dest / name)
    return dest


def run(*argv: str | Path, cwd: Path) -> str:
    """Run a command, failing the test with its output if it fails."""
    env = {k: v for k, v in os.environ.items() if k not in ("VIRTUAL_ENV", "PYTHONPATH")}
    done = subprocess.run([str(a) for a in argv], cwd=cwd, capture_output=True, text=True,
                          env={**env, "OMP_NUM_THREADS": "1"})
    assert done.returncode == 0, f"{argv} exited {done.returncode}:\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}"
    return done.stdout


@pytest.mark.slow
def test_core_install_runs_train_evaluate_and_certify(tmp_path: Path) -> None:
    start = time.perf_counter()
    env = tmp_path / "venv"
    venv.EnvBuilder(with_pip=True).create(env)
    bin_dir = env / "bin"
    run(bin_dir / "pip", "install", "--quiet", "--no-compile", copy_package(tmp_path / "pkg"), cwd=tmp_path)
    installed = time.perf_counter()
    assert "certify" in run(bin_dir / "tirl", "--help", cwd=tmp_path)
    run(bin_dir / "tirl", "train", "--env", "InvertedPendulum-v5", "--defense", "vq", "--codebook-size", "50",
        "--steps", "300", "--warmup", "100", "--eval-every", "300", "--checkpoint-every", "300", "--threads", "1",
        "--out", tmp_path / "run", cwd=tmp_path)
    [summary] = json.loads(run(bin_dir / "tirl", "evaluate", tmp_path / "run", "--attacks", "random,min-q,pa-ad",
                               "--attack-budget", "0.001", "--episodes", "1", "--max-steps", "50", "--json",
                               cwd=tmp_path))
    assert summary["method"] == "SAC-TIRL-VQ" and any(column.startswith("pa-ad") for column in summary["scores"])
    assert "certified steps" in run(bin_dir / "tirl", "certify", tmp_path / "run", "--episodes", "1",
                                    "--max-steps", "50", cwd=tmp_path)
    print(f"core install {installed - start:.0f} s, commands {time.perf_counter() - installed:.0f} s",
          file=sys.stderr)
