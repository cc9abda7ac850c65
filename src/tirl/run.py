"""A run directory: resolved config, checkpoints (crash-safe), TensorBoard logs, evaluation log.

Layout:
  config.json                     the resolved TrainConfig
  checkpoints/latest.json         points at the newest complete checkpoint directory
  checkpoints/step_<N>/           agent.pt (weights-only torch), replay.npz, manifest.json
  evals.jsonl                     periodic deterministic evaluation returns
  tb/                             TensorBoard scalars
  provenance.json                 only in an exported run (`tirl export`): the run it was copied from
A checkpoint directory is complete before latest.json is switched to it, so a kill at any moment
leaves the previous checkpoint intact. Evaluations write into the run they evaluate, except for an
exported (shipped) or read-only one, whose results go to a per-user cache (`output_dir`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tirl.agent.sac import SAC, SACConfig
from tirl.checkpoint import (load_torch, read_json, save_torch, verify_manifest, write_json,
                             write_manifest, atomic_write)
from tirl.envs import spaces
from tirl.errors import UsageError
from tirl.normalizer import Normalizer
from tirl.presets import preset
from tirl.transforms import is_spec, make_transform


PROVENANCE = "provenance.json"  # written by `tirl export`: marks an exported, evaluation-only run
TARGET = "critic_target."  # the target critics' weights: training reads them, an export leaves them out
# TrainConfig keys added after the first runs
LATER_FEATURES = ("atla_steps", "atla_eps", "atla_every", "atla_ramp", "precision", "action_range")


def is_later_feature_off(key: str, value: Any) -> bool:
    """Whether a TrainConfig key was added after the first runs and is at its default (off) value: run hashes
    leave it out, so old runs keep theirs."""
    return key in LATER_FEATURES and TrainConfig.is_default(key, value)


@dataclass(frozen=True)
class TrainConfig:
    """Everything that defines a training run; saved as config.json."""

    env_id: str
    defense: str = "none"
    bin_width: float | None = None
    codebook_size: int | None = None
    bdr_mode: str = "round"
    vq_mode: str = "kmeans"
    steps: int | None = None
    seed: int = 0
    warmup_steps: int | None = None
    norm_freeze: str = "warmup"
    eval_every: int = 10_000
    eval_episodes: int = 10
    checkpoint_every: int = 10_000
    replay_size: int = 1_000_000
    sa_reg: float = 0.0  # kappa of the SA regularizer (SAC-SA, tirl.agent.sa); 0 is off
    sa_eps: float | None = None  # its eps-ball radius (default with sa_reg > 0: the preset attack eps)
    sa_steps: int = 5  # its PGD steps per update
    sa_ramp: int | None = None  # steps to ramp the radius from 0 (default: a quarter of the post-warm-up steps)
    atla_steps: int = 0  # PA-ATLA (tirl.agent.atla): PPO steps per director training; 0 is off
    atla_eps: float | None = None  # its adversary's radius (default with atla_steps > 0: the preset attack eps)
    atla_every: int | None = None  # steps between director trainings (default: a quarter of the post-warm-up steps)
    atla_ramp: int | None = None  # steps to ramp its radius from 0, warm-starting each director; None: neither (the
    # PA-ATLA of the runs before it; `tirl train --pa-atla` sets a quarter of the post-warm-up steps)
    precision: str = "fp32"  # "bf16": the SAC update's matmuls under bf16 autocast (tirl.agent.sac)
    action_range: str = "env"  # "unit": the policy's [-1, 1] sent unscaled (tirl.envs; the official code's)
    origin: str = "tirl"  # "tirl", or "sb3-sac" / "sb3-td3" / "sb3-ppo" for a model imported by `tirl sb3 import`
    sac: SACConfig = field(default_factory=SACConfig)

    def resolved(self) -> "TrainConfig":
        """Fill unset values from the environment's paper preset."""
        p = preset(self.env_id)
        r = dataclasses.replace(
            self,
            bin_width=p.bin_width if self.bin_width is None else self.bin_width,
            codebook_size=p.codebook_size if self.codebook_size is None else self.codebook_size,
            steps=p.train_steps if self.steps is None else self.steps,
            warmup_steps=p.warmup_steps if self.warmup_steps is None else self.warmup_steps,
        )
        quarter = max(r.steps - r.warmup_steps, 0) // 4
        if r.sa_reg > 0:
            r = dataclasses.replace(r, sa_eps=p.attack_eps if r.sa_eps is None else r.sa_eps,
                                    sa_ramp=quarter if r.sa_ramp is None else r.sa_ramp)
        if r.atla_steps > 0:
            r = dataclasses.replace(r, atla_eps=p.attack_eps if r.atla_eps is None else r.atla_eps,
                                    atla_every=max(quarter, 1) if r.atla_every is None else r.atla_every)
        return r

    @classmethod
    def is_default(cls, key: str, value: Any) -> bool:
        """Whether a config value (sac.<name> for the SAC ones) is its field's default: row labels name the
        values rival rows differ in, but not a default one (SAC (norm_freeze=never) beside plain SAC)."""
        head, _, name = key.partition(".")
        fields = dataclasses.fields(SACConfig) if head == "sac" and name else dataclasses.fields(cls)
        return any(f.name == (name or head) and f.default is not dataclasses.MISSING and f.default == value
                   for f in fields)

    def to_json(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["sac"]["hidden"] = list(self.sac.hidden)
        return d

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> "TrainConfig":
        d = dict(d)
        sac = dict(d.pop("sac"))
        sac["hidden"] = tuple(sac["hidden"])
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise UsageError(f"config has unknown keys {sorted(unknown)}")
        return cls(sac=SACConfig(**as_declared(SACConfig, sac)), **as_declared(cls, d))


def as_declared(cls: type, values: dict[str, Any]) -> dict[str, Any]:
    """Integers given for float fields as floats, so `sa_reg: 0` and the default 0.0 are one config (and hash)."""
    floats = {f.name for f in dataclasses.fields(cls) if f.type in ("float", "float | None")}
    return {k: float(v) if k in floats and isinstance(v, int) and not isinstance(v, bool) else v
            for k, v in values.items()}


def method_name(config: TrainConfig, defense: str | None) -> str:
    """The paper's row label: SAC, SAC-TIRL-BDR, SAC-TIRL-VQ, SAC-TIRL-AED, ...; SAC-SA, SAC-TIRL-VQ+SA with
    the SA regularizer, SAC-PA-ATLA with PA-ATLA; SB3-SAC, SB3-SAC-TIRL-VQ, ... for imported models; a test-time
    T spec in place of the agent's own: "SAC-TIRL-BDR [test T: bdr:0.1:floor]"."""
    if defense is not None and is_spec(defense):
        return f"{method_name(config, None)} [test T: {defense}]"
    base = "SAC" if config.origin == "tirl" else config.origin.upper()
    parts = [] if config.defense == "none" else [config.defense.upper()]
    if defense is not None:
        head, bracket, settings = defense.partition("[")  # aed, or a variant aed[clean_fraction=0.5]
        parts.append(head.upper() + bracket + settings if head in ("aed", "vaed") else Path(defense).name)
    sa = (["SA"] if config.sa_reg > 0 else []) + (["PA-ATLA"] if config.atla_steps > 0 else [])
    return f"{base}-TIRL-" + "+".join(parts + sa) if parts else "-".join([base, *sa])


def build_agent(config: TrainConfig) -> tuple[SAC, Normalizer]:
    """A fresh agent and normalizer for a resolved config."""
    obs_dim, act_dim = spaces(config.env_id)
    transform = make_transform(config.defense, obs_dim, bin_width=config.bin_width,
                               codebook_size=config.codebook_size, bdr_mode=config.bdr_mode,
                               vq_mode=config.vq_mode)
    agent = SAC(obs_dim, act_dim, transform, config.sac, bf16=config.precision == "bf16")
    if config.origin == "sb3-ppo":  # an imported PPO model: clipped Gaussian actor, no Q critic
        from tirl.integrations.sb3_import import as_ppo

        as_ppo(agent)
    return agent, Normalizer(obs_dim)


class RunDir:
    """Reads and writes one run directory."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self.ckpt_root = self.path / "checkpoints"

    @property
    def config_path(self) -> Path:
        return self.path / "config.json"

    def exists(self) -> bool:
        return self.config_path.exists()

    def config(self) -> TrainConfig:
        if not self.exists():
            raise UsageError(f"{self.path} is not a tirl run directory (no config.json)")
        return TrainConfig.from_json(read_json(self.config_path))

    def exported(self) -> bool:
        """Made by `tirl export` (its provenance.json names the source run): evaluation-only, often shipped."""
        path = self.path / PROVENANCE
        return path.exists() and "source" in read_json(path)

    def write_config(self, config: TrainConfig) -> None:
        write_json(self.config_path, config.to_json())

    def latest(self) -> Path | None:
        pointer = self.ckpt_root / "latest.json"
        if not pointer.exists():
            return None
        return self.ckpt_root / read_json(pointer)["dir"]

    def latest_step(self) -> int | None:
        """The step of the newest complete checkpoint (None before the first)."""
        pointer = self.ckpt_root / "latest.json"
        return read_json(pointer)["step"] if pointer.exists() else None

    def save_checkpoint(self, step: int, state: dict[str, Any], replay) -> Path:
        """Write step_<N>/ completely, switch latest.json to it, then drop older checkpoints."""
        name = f"step_{step:010d}"
        d = self.ckpt_root / name
        if d.exists():
            shutil.rmtree(d)
        d.mkdir(parents=True)
        save_torch(d / "agent.pt", state)
        names = ["agent.pt"]
        if replay is not None:
            atomic_write(d / "replay.npz", replay.save)
            names.append("replay.npz")
        write_manifest(d, names)
        write_json(self.ckpt_root / "latest.json", {"dir": name, "step": step})
        for old in self.ckpt_root.glob("step_*"):
            if old.name != name:
                shutil.rmtree(old, ignore_errors=True)
        return d

    def load_state(self) -> tuple[dict[str, Any], Path]:
        """The newest checkpoint's state dict (checksums verified) and its directory."""
        d = self.latest()
        if d is None:
            raise UsageError(f"run {self.path} has no checkpoint yet")
        verify_manifest(d)
        return load_torch(d / "agent.pt"), d

    def log_eval(self, record: dict[str, Any]) -> None:
        with open(self.path / "evals.jsonl", "a") as f:
            f.write(json.dumps(record) + "\n")

    def curve(self) -> list[list[float]]:
        """The periodic evaluations as [step, mean return] pairs, oldest first (none before the first)."""
        path = self.path / "evals.jsonl"
        records = [json.loads(line) for line in path.read_text().splitlines() if line.strip()] if path.exists() else []
        return [[r["step"], r["mean"]] for r in records]


def user_cache() -> Path:
    """$XDG_CACHE_HOME/tirl (default ~/.cache/tirl): what tirl keeps for agents it must not write into."""
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "tirl"


def output_dir(run: Path) -> Path:
    """Where evaluating a run writes by default: the run itself for a run you trained; for an exported or
    read-only one, user_cache()/agents/<name>-<hash of its resolved path and checkpoint>."""
    rd = RunDir(run)
    if not rd.exported() and os.access(rd.path, os.W_OK):
        return rd.path
    latest = rd.latest()
    checkpoint = (latest / "manifest.json").read_text() if latest is not None else ""
    key = hashlib.sha256(f"{rd.path.resolve()}\n{checkpoint}".encode()).hexdigest()[:16]
    return user_cache() / "agents" / f"{rd.path.resolve().name}-{key}"


def prepare_output(run: Path, out: Path) -> Path:
    """Make out ready for evaluating run: its attackers/ gains the run's cached attackers (hard links, or
    copies across file systems) that it lacks, so shipped RS critics and PA-AD directors are reused."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    shipped = Path(run) / "attackers"
    if out.resolve() == Path(run).resolve() or not shipped.is_dir():
        return out
    (out / "attackers").mkdir(exist_ok=True)
    for source in shipped.iterdir():
        target = out / "attackers" / source.name
        if source.is_file() and not target.exists():
            try:
                os.link(source, target)
            except OSError:
                shutil.copy2(source, target)
    return out


def agent_state(agent: SAC, normalizer: Normalizer) -> dict[str, Any]:
    return {"model": agent.state_dict(), "optimizer": agent.optimizer.state_dict(),
            "normalizer": normalizer.state_dict()}


def load_agent(run: Path | str) -> tuple[SAC, Normalizer, TrainConfig]:
    """The trained agent of a run, with its frozen normalizer, ready for evaluation."""
    rd = RunDir(Path(run))
    config = rd.config()
    state, _ = rd.load_state()
    agent, normalizer = build_agent(config)
    restore(agent, normalizer, state, config)
    normalizer.freeze()
    agent.eval()
    return agent, normalizer, config


def restore(agent: SAC, normalizer: Normalizer, state: dict[str, Any], config: TrainConfig) -> None:
    """Load weights, checking they belong to this environment and defense."""
    if "normalizer" not in state:
        raise UsageError("checkpoint has no normalizer statistics")
    model = state["model"]
    if not any(k.startswith(TARGET) for k in model):  # an export (tirl.export): rebuilt from the critics
        critics = {k.removeprefix("critic."): v for k, v in model.items() if k.startswith("critic.")}
        model = {**model, **{TARGET + k: v for k, v in critics.items()}}
    try:
        agent.load_state_dict(model)
        if "optimizer" in state:
            agent.optimizer.load_state_dict(state["optimizer"])
    except (RuntimeError, KeyError, ValueError) as e:
        raise UsageError(f"checkpoint does not match {config.env_id} with defense {config.defense!r} "
                         f"({str(e).splitlines()[0][:120]})") from None
    normalizer.load_state_dict(state["normalizer"])
    if normalizer.dim != agent.obs_dim:
        raise UsageError(f"normalizer has dim {normalizer.dim}, {config.env_id} needs {agent.obs_dim}")
