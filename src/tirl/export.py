"""Exporting a trained run as a small, evaluation-only run directory (the shipped demo agents).

An exported run keeps what evaluation needs and nothing else: config.json, one checkpoint with the
model weights (policy, critics, codebook) and the frozen normalizer, but no target critics, optimizer
state or replay buffer; the run's denoisers and cached attackers (the chosen RS critics, the PA-AD
directors without their PPO value function; all of them, or only those an evaluation at one
learned-attack budget loads), whose cache keys are the victim's weight digest and so stay valid; the
training command and evaluation log.
"""

from __future__ import annotations

import shutil
from collections.abc import Sequence
from pathlib import Path

from tirl.checkpoint import load_torch, save_torch, write_json
from tirl.errors import UsageError
from tirl.run import PROVENANCE, TARGET, RunDir, TrainConfig

CARRIED = ("denoisers", "attackers")  # sub-directories evaluation reuses
# not shipped: full RS critic ensembles (evaluation loads only the chosen critic), unfinished writes
TRAINING_ONLY = ("robust-sarsa-critics-*", ".*.tmp")
DEFAULTS = TrainConfig(env_id="InvertedPendulum-v5")


def train_command(config: TrainConfig) -> str:
    """The `tirl train` command line that reproduces a config (flags for the values it sets)."""
    config = config.resolved()
    flags = [f"--env {config.env_id}", f"--defense {config.defense}"]
    if config.defense == "bdr":
        flags += [f"--bin-width {config.bin_width:g}", f"--bdr-mode {config.bdr_mode}"]
    if config.defense == "vq":
        flags += [f"--codebook-size {config.codebook_size}", f"--vq-mode {config.vq_mode}"]
    flags += [f"--steps {config.steps}", f"--seed {config.seed}", f"--warmup {config.warmup_steps}"]
    if config.sa_reg > 0:
        flags += [f"--sa-reg {config.sa_reg:g}", f"--sa-eps {config.sa_eps:g}", f"--sa-steps {config.sa_steps}",
                  f"--sa-ramp {config.sa_ramp}"]
    if config.atla_steps > 0:
        flags += ["--pa-atla", f"--atla-steps {config.atla_steps}", f"--atla-eps {config.atla_eps:g}",
                  f"--atla-every {config.atla_every}"]
        flags += [] if config.atla_ramp is None else [f"--atla-ramp {config.atla_ramp}"]
    flags.append(f"--precision {config.precision}")  # the CLI's default (auto) depends on the machine
    for name in ("norm_freeze", "action_range", "eval_every", "checkpoint_every"):
        if getattr(config, name) != getattr(DEFAULTS, name):
            flags.append(f"--{name.replace('_', '-')} {getattr(config, name)}")
    return "tirl train " + " ".join(flags)


def learned_attackers(run: Path, budget: float, denoisers: Sequence[str]) -> set[str]:
    """Names of the cached attackers that evaluating run at this learned-attack budget loads: Robust Sarsa and
    PA-AD at the preset eps, gray- and white-box, against the run's own T and with each of these denoisers."""
    from tirl.attacks import LEARNED_ATTACKS
    from tirl.evaluation import EvalSettings, attacker_files, validate

    every = [EvalSettings(attacks=LEARNED_ATTACKS, threats=("gray", "white"), budget=budget, defense=defense)
             for defense in (None, *denoisers)]
    validate(every[0])
    return {path.name for settings in every for path in attacker_files(run, settings)}


def shipped_denoisers(src: Path, names: Sequence[str]) -> dict[str, Path]:
    """File name in the export -> the fit of src it copies: each named fit ('aed', 'vaed' or a variant such as
    'aed[clean_fraction=0.5]') as its kind's plain file, which `--defense aed` / `vaed` then loads."""
    from tirl.denoiser import DEFENSE_KIND, resolve

    shipped: dict[str, Path] = {}
    for name in names:
        defense = name.partition("[")[0]
        path = resolve(src, name)
        if defense not in DEFENSE_KIND or not path.is_file():
            raise UsageError(f"no denoiser {name!r} in {src}; valid: aed, vaed or a variant such as "
                             "aed[clean_fraction=0.5], fitted to the run")
        if f"{DEFENSE_KIND[defense]}.pt" in shipped:
            raise UsageError(f"two {defense} denoisers given ({name!r}); an export ships one of each kind")
        shipped[f"{DEFENSE_KIND[defense]}.pt"] = path
    return shipped


def export_run(src: Path, dest: Path, attack_budget: float | None = None, denoisers: Sequence[str] = ()) -> Path:
    """Write the evaluation-only copy of run src into dest (which must not hold anything yet). With denoisers,
    only those fits ship (shipped_denoisers); with attack_budget, only the cached attackers learned_attackers
    names for the run and the shipped denoisers."""
    from tirl.attacks.paad import without_value_function
    from tirl.denoiser import fitted

    source = RunDir(src)
    config = source.config()
    state, _ = source.load_state()
    if dest.exists() and any(dest.iterdir()):
        raise UsageError(f"{dest} exists and is not empty; choose another destination")
    chosen = shipped_denoisers(src, denoisers) if denoisers else None
    kept = None if attack_budget is None else learned_attackers(src, attack_budget, denoisers or fitted(src))
    step = int(state["progress"]["step"]) if "progress" in state else 0
    tmp = dest.with_name(dest.name + ".partial")
    shutil.rmtree(tmp, ignore_errors=True)
    out = RunDir(tmp)
    tmp.mkdir(parents=True)
    out.write_config(config)
    model = {k: v for k, v in state["model"].items() if not k.startswith(TARGET)}
    out.save_checkpoint(step, {"model": model, "normalizer": state["normalizer"],
                               "progress": state.get("progress", {"step": step})}, replay=None)
    for name in CARRIED:
        if (source.path / name).is_dir():
            shutil.copytree(source.path / name, tmp / name, ignore=shutil.ignore_patterns(*TRAINING_ONLY))
    if kept is not None and (tmp / "attackers").is_dir():
        for path in (tmp / "attackers").iterdir():
            if path.name not in kept:
                path.unlink()
    for path in (tmp / "attackers").glob("pa-ad-*.pt"):
        save_torch(path, {"director": without_value_function(load_torch(path)["director"])})
    if chosen is not None:
        shutil.rmtree(tmp / "denoisers")
        (tmp / "denoisers").mkdir()
        for name, path in chosen.items():
            shutil.copy2(path, tmp / "denoisers" / name)
            if path.with_suffix(".json").exists():  # the fit's settings and metrics
                shutil.copy2(path.with_suffix(".json"), (tmp / "denoisers" / name).with_suffix(".json"))
    if (source.path / "evals.jsonl").exists():
        shutil.copy2(source.path / "evals.jsonl", tmp / "evals.jsonl")
    write_json(tmp / PROVENANCE, {"source": str(src), "step": step, "train_command": train_command(config)})
    if dest.exists():
        dest.rmdir()
    tmp.rename(dest)
    return dest
