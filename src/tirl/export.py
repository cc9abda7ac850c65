"""Exporting a trained run as a small, evaluation-only run directory (the shipped demo agents).

An exported run keeps what evaluation needs and nothing else: config.json, one checkpoint with the
model weights (policy, critics, codebook) and the frozen normalizer, but no optimizer state and no
replay buffer; the run's denoisers and cached attackers (the chosen RS critics, PA-AD directors),
whose cache keys are the victim's weight digest and so stay valid; the training command and
evaluation log.
"""

from __future__ import annotations

import shutil
from pathlib import Path

from tirl.checkpoint import write_json
from tirl.errors import UsageError
from tirl.run import PROVENANCE, RunDir, TrainConfig

CARRIED = ("denoisers", "attackers")  # sub-directories evaluation reuses
# not shipped: full RS critic ensembles (evaluation loads only the chosen critic), unfinished writes
TRAINING_ONLY = ("robust-sarsa-critics-*", ".*.tmp")
DEFAULTS = TrainConfig(env_id="InvertedPendulum-v5")


def train_command(config: TrainConfig) -> str:
    """The `tirl train` command line that reproduces a config (flags for the values it sets)."""
    flags = [f"--env {config.env_id}", f"--defense {config.defense}"]
    if config.defense == "bdr":
        flags += [f"--bin-width {config.bin_width:g}", f"--bdr-mode {config.bdr_mode}"]
    if config.defense == "vq":
        flags += [f"--codebook-size {config.codebook_size}", f"--vq-mode {config.vq_mode}"]
    flags += [f"--steps {config.steps}", f"--seed {config.seed}", f"--warmup {config.warmup_steps}"]
    for name in ("norm_freeze", "action_range", "eval_every", "checkpoint_every"):
        if getattr(config, name) != getattr(DEFAULTS, name):
            flags.append(f"--{name.replace('_', '-')} {getattr(config, name)}")
    return "tirl train " + " ".join(flags)


def export_run(src: Path, dest: Path) -> Path:
    """Write the evaluation-only copy of run src into dest (which must not hold anything yet)."""
    source = RunDir(src)
    config = source.config()
    state, _ = source.load_state()
    if dest.exists() and any(dest.iterdir()):
        raise UsageError(f"{dest} exists and is not empty; choose another destination")
    step = int(state["progress"]["step"]) if "progress" in state else 0
    tmp = dest.with_name(dest.name + ".partial")
    shutil.rmtree(tmp, ignore_errors=True)
    out = RunDir(tmp)
    tmp.mkdir(parents=True)
    out.write_config(config)
    out.save_checkpoint(step, {"model": state["model"], "normalizer": state["normalizer"],
                               "progress": state.get("progress", {"step": step})}, replay=None)
    for name in CARRIED:
        if (source.path / name).is_dir():
            shutil.copytree(source.path / name, tmp / name, ignore=shutil.ignore_patterns(*TRAINING_ONLY))
    if (source.path / "evals.jsonl").exists():
        shutil.copy2(source.path / "evals.jsonl", tmp / "evals.jsonl")
    write_json(tmp / PROVENANCE, {"source": str(src), "step": step, "train_command": train_command(config)})
    if dest.exists():
        dest.rmdir()
    tmp.rename(dest)
    return dest
