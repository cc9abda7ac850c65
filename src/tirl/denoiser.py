"""Training TIRL-AED / TIRL-VAED denoisers from a trained run's replay buffer, and loading them.

Data (no extra environment interaction): the raw observations of the run's newest replay buffer,
standardized with the run's frozen normalizer. A uniform random subset of `holdout` states is kept
aside to report held-out reconstruction errors; `max_states` optionally caps the training states
(uniform subsample without replacement).

Perturbed inputs s~ come from white-box attacks on the agent the denoiser protects (an undefended
agent, so T_t is the identity): Min Q (paper), Action Diff (official code) or both ("mix": the
attacks alternate over random chunks of states), at the paper's denoiser eps unless given. A
`clean_fraction` of the states is left unperturbed (the official code uses 0.5). The attacks do not
depend on the denoiser, so instead of attacking every minibatch we precompute one perturbed set of
all training states in chunks of `attack_batch` and refresh it (new random starts, new clean/attack
assignment) every `refresh_every` epochs: the attack then costs ceil(epochs / refresh_every) passes.
Defaults: 60 epochs (about 12k Adam steps on 1e5 states), refreshed once (every 30 epochs: 2 attack
passes), which keeps training on 1e5 states within about a minute and a half of CPU on this machine
(bench/denoiser_train.py). The fitting runs on one torch thread (its 512 x 64 layers gain nothing
from more); the attack uses the caller's threads.

Saved as <run>/denoisers/<kind>.pt (weights-only: config + state dict) and <kind>.json (metrics).
"""

from __future__ import annotations

import dataclasses
import math
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np
import torch
from tqdm import tqdm

from tirl.agent.replay import ReplayBuffer
from tirl.attacks import Attack, Victim, make_attack
from tirl.checkpoint import load_torch, save_torch, write_json
from tirl.errors import UsageError
from tirl.normalizer import Normalizer
from tirl.presets import preset
from tirl.run import RunDir, TrainConfig, load_agent
from tirl.transforms.denoise import DENOISERS, VAE_BETA, Denoiser, make_denoiser

DEFAULT_EPOCHS = 60
REFRESH_EVERY = 30
TRAIN_ATTACKS = {"min-q": ("min-q",), "action-diff": ("action-diff",), "mix": ("min-q", "action-diff")}
DEFENSE_KIND = {"aed": "ae", "vaed": "vae"}
FORMAT = "tirl-denoiser/1"
REQUIRED = {"kind", "dim", "beta", "env_id"}  # config keys load_denoiser needs


@dataclass(frozen=True)
class DenoiserConfig:
    """Everything that defines one denoiser training; saved with the weights."""

    kind: str = "ae"
    eps: float | None = None  # None: the paper's denoiser eps for the run's environment
    attack: str = "min-q"
    clean_fraction: float = 0.0
    epochs: int = DEFAULT_EPOCHS
    refresh_every: int = REFRESH_EVERY
    batch_size: int = 512
    attack_batch: int = 4096
    max_states: int | None = None
    holdout: int = 2000
    beta: float = VAE_BETA
    lr: float = 3e-4
    seed: int = 0

    def validate(self) -> None:
        """Reject bad settings with one clear line before any work is done."""
        if self.kind not in DENOISERS:
            raise UsageError(f"unknown denoiser kind {self.kind!r}; valid: {', '.join(DENOISERS)}")
        if self.attack not in TRAIN_ATTACKS:
            raise UsageError(f"unknown denoiser training attack {self.attack!r}; valid: {', '.join(TRAIN_ATTACKS)}")
        if self.eps is not None and not (self.eps >= 0 and math.isfinite(self.eps)):
            raise UsageError(f"--eps must be a finite number >= 0, got {self.eps}")
        if not 0.0 <= self.clean_fraction <= 1.0:
            raise UsageError(f"--clean-fraction must be in [0, 1], got {self.clean_fraction}")
        if not self.beta >= 0:
            raise UsageError(f"--beta must be >= 0, got {self.beta}")
        for flag, value in (("--epochs", self.epochs), ("--refresh-every", self.refresh_every),
                            ("--batch-size", self.batch_size), ("--attack-batch", self.attack_batch)):
            if value < 1:
                raise UsageError(f"{flag} must be >= 1, got {value}")
        if self.max_states is not None and self.max_states < 1:
            raise UsageError(f"--max-states must be >= 1, got {self.max_states}")
        if self.holdout < 0:
            raise UsageError(f"--holdout must be >= 0, got {self.holdout}")


@dataclass
class TrainedDenoiser:
    """The result of `train_denoiser`: the module, where it was saved, and its metrics."""

    denoiser: Denoiser
    path: Path
    metrics: dict[str, Any]


def denoiser_path(run: Path, kind: str) -> Path:
    """Where a run keeps its denoiser of a kind: <run>/denoisers/<kind>.pt."""
    return Path(run) / "denoisers" / f"{kind}.pt"


def replay_states(run: Path) -> np.ndarray:
    """The raw observations stored in the run's newest replay buffer."""
    latest = RunDir(Path(run)).latest()
    path = None if latest is None else latest / "replay.npz"
    if path is None or not path.exists():
        raise UsageError(f"run {run} has no stored replay states (expected checkpoints/<newest>/replay.npz)")
    states = ReplayBuffer.load(path).states()
    if len(states) == 0:
        raise UsageError(f"run {run} has an empty replay buffer")
    return states


def split_states(states: np.ndarray, normalizer: Normalizer,
                 config: DenoiserConfig) -> tuple[torch.Tensor, torch.Tensor]:
    """A uniform random split into (training, held-out) states, each standardized."""
    order = torch.randperm(len(states), generator=torch.Generator().manual_seed(config.seed)).numpy()
    n_hold = min(config.holdout, len(states) // 10)
    train = order[n_hold:] if config.max_states is None else order[n_hold:n_hold + config.max_states]
    return torch.from_numpy(normalizer(states[train])), torch.from_numpy(normalizer(states[order[:n_hold]]))


def training_attacks(name: str, eps: float, generator: torch.Generator | None = None) -> list[Attack]:
    """The attacks (default PGD settings) that generate s~ for a --attack choice."""
    return [make_attack(a, eps, generator=generator) for a in TRAIN_ATTACKS[name]]


def perturb(attacks: list[Attack], victim: Victim, s: torch.Tensor, clean_fraction: float, chunk: int,
            generator: torch.Generator, report: Callable[[int, int], None] | None = None) -> torch.Tensor:
    """s~ for every row of s: a random clean_fraction stays clean, the rest is attacked in chunks."""
    out = s.clone()
    order = torch.randperm(len(s), generator=generator)
    chunks = order[round(clean_fraction * len(s)):].split(chunk)
    for i, idx in enumerate(chunks):
        out[idx] = attacks[i % len(attacks)](victim, s[idx])
        if report is not None:
            report(i + 1, len(chunks))
    return out


@contextmanager
def single_thread() -> Iterator[None]:
    """Run tiny-matrix work (512 x 64 layers) on one torch thread: OpenMP sync costs more than it saves."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def fit_epoch(denoiser: Denoiser, optimizer: torch.optim.Optimizer, clean: torch.Tensor, noisy: torch.Tensor,
              batch_size: int, generator: torch.Generator) -> dict[str, float]:
    """One shuffled pass over (s~, s) pairs; returns the mean loss parts."""
    denoiser.train()
    totals: dict[str, torch.Tensor] = {}
    order = torch.randperm(len(clean), generator=generator)
    with single_thread():
        for idx in order.split(batch_size):
            loss, parts = denoiser.objective(noisy[idx], clean[idx])
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            for k, v in parts.items():
                totals[k] = totals.get(k, 0.0) + v * len(idx)
    denoiser.eval()
    return {k: float(v) / len(clean) for k, v in totals.items()}


@torch.no_grad()
def reconstruction_errors(denoiser: Denoiser, clean: torch.Tensor, noisy: torch.Tensor) -> dict[str, float]:
    """Mean l2 errors: perturbation ||s~ - s||, denoised ||D(s~) - s|| and clean ||D(s) - s||."""
    return {"perturbation_l2": float((noisy - clean).norm(dim=-1).mean()),
            "denoised_l2": float((denoiser(noisy) - clean).norm(dim=-1).mean()),
            "clean_l2": float((denoiser(clean) - clean).norm(dim=-1).mean())}


def undefended_victim(run: Path) -> tuple[Victim, Normalizer, TrainConfig]:
    """The run's agent as a white-box victim with frozen weights; denoisers protect agents trained with T_t = id."""
    agent, normalizer, train_config = load_agent(run)
    if train_config.defense != "none":
        raise UsageError(f"denoisers protect an undefended agent; {run} was trained with defense "
                         f"{train_config.defense!r}")
    agent.requires_grad_(False)
    return Victim(agent.actor, agent.critic, agent.transform, threat="white"), normalizer, train_config


def train_denoiser(run: Path, config: DenoiserConfig, out: Path | None = None,
                   progress: bool = True) -> TrainedDenoiser:
    """Train a denoiser for the run's agent from its replay buffer; save it to out (default: in the run)."""
    config.validate()
    run = Path(run)
    RunDir(run).config()  # one clear line for a directory that is not a run
    states = replay_states(run)
    victim, normalizer, train_config = undefended_victim(run)
    eps = preset(train_config.env_id).denoiser_eps if config.eps is None else config.eps
    clean, heldout = split_states(states, normalizer, config)
    t0 = time.perf_counter()
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(config.seed)
        gen = torch.Generator().manual_seed(config.seed)
        attacks = training_attacks(config.attack, eps, gen)
        denoiser, final = fit_denoiser(config, victim, attacks, clean, gen, progress)
        held = perturb(attacks, victim, heldout, 0.0, config.attack_batch, gen)
    metrics = {"env_id": train_config.env_id, "eps": eps, "train_states": len(clean), "heldout_states": len(heldout),
               "wall_s": time.perf_counter() - t0, "train": final,
               "heldout": reconstruction_errors(denoiser, heldout, held) if len(heldout) else None}
    meta = {**dataclasses.asdict(config), "eps": eps, "env_id": train_config.env_id, "dim": denoiser.dim,
            "checkpoint": RunDir(run).latest().name}
    path = denoiser_path(run, config.kind) if out is None else Path(out)
    save_denoiser(path, denoiser, meta)
    write_json(path.with_suffix(".json"), {"config": meta, "metrics": metrics})
    return TrainedDenoiser(denoiser, path, metrics)


def fit_denoiser(config: DenoiserConfig, victim: Victim, attacks: list[Attack], clean: torch.Tensor,
                 gen: torch.Generator, progress: bool) -> tuple[Denoiser, dict[str, float]]:
    """The epoch loop with a perturbed set refreshed every `refresh_every` epochs; also a log (last losses, times)."""
    options = {"beta": config.beta} if config.kind == "vae" else {}
    denoiser = make_denoiser(config.kind, clean.shape[1], **options)
    optimizer = torch.optim.Adam(denoiser.parameters(), lr=config.lr, fused=True)
    bar = tqdm(range(config.epochs), disable=not progress, unit="epoch", dynamic_ncols=True,
               desc=f"denoiser {config.kind}")

    def report(i: int, n: int) -> None:
        bar.set_postfix_str(f"attacking {i}/{n}")

    log = {"attack_s": 0.0, "fit_s": 0.0}
    for epoch in bar:
        t = time.perf_counter()
        if epoch % config.refresh_every == 0:
            noisy = perturb(attacks, victim, clean, config.clean_fraction, config.attack_batch, gen, report)
        t2 = time.perf_counter()
        parts = fit_epoch(denoiser, optimizer, clean, noisy, config.batch_size, gen)
        log["attack_s"] += t2 - t
        log["fit_s"] += time.perf_counter() - t2
        bar.set_postfix({k: f"{v:.4g}" for k, v in parts.items()})
    bar.close()
    return denoiser, {**parts, **log}


def save_denoiser(path: Path, denoiser: Denoiser, meta: dict[str, Any]) -> None:
    """Weights-only, atomic: the config as plain values plus the state dict."""
    save_torch(path, {"format": FORMAT, "config": meta, "model": denoiser.state_dict()})


def variant(defense: str, options: dict[str, Any]) -> str:
    """The test-time defense name of a denoiser fitted with settings beside the defaults: aed, or
    aed[clean_fraction=0.5] (a file of its own, so one run can hold several fits of a kind)."""
    return f"{defense}[{','.join(f'{k}={v}' for k, v in sorted(options.items()))}]" if options else defense


def resolve(run: Path, name: str) -> Path:
    """'aed' / 'vaed' -> the run's denoiser of that kind, 'aed[<settings>]' -> its variant (see variant);
    anything else is a path (absolute or in the run)."""
    if name in DEFENSE_KIND:
        return denoiser_path(run, DEFENSE_KIND[name])
    head, bracket, settings = name.partition("[")
    if head in DEFENSE_KIND and bracket and settings.endswith("]") and "/" not in settings:
        return Path(run) / "denoisers" / f"{DEFENSE_KIND[head]}[{settings}.pt"
    path = Path(name)
    return path if path.is_absolute() else Path(run) / path


def fitted(run: Path) -> list[str]:
    """The denoiser defenses ('aed', 'vaed') a run has fitted, in that order."""
    return [name for name in DEFENSE_KIND if resolve(run, name).exists()]


def load_denoiser(run_path: Path, name: str) -> Denoiser:
    """The test-time T_d of a run ('aed', 'vaed' or a denoiser file), in eval mode, weights frozen."""
    path = resolve(Path(run_path), name)
    if not path.exists():
        kind = DEFENSE_KIND.get(name)
        hint = f"; train it with `tirl denoiser train {run_path} --kind {kind}`" if kind else ""
        raise UsageError(f"no denoiser at {path}{hint}")
    blob = load_torch(path)
    if not isinstance(blob, dict) or blob.get("format") != FORMAT or not REQUIRED <= set(blob.get("config", {})):
        raise UsageError(f"{path} is not a tirl denoiser file")
    meta = blob["config"]
    _check_env(Path(run_path), meta, path)
    denoiser = make_denoiser(meta["kind"], meta["dim"], **({"beta": meta["beta"]} if meta["kind"] == "vae" else {}))
    try:
        denoiser.load_state_dict(blob["model"])
    except (RuntimeError, KeyError) as e:
        first = str(e).splitlines()[0][:100]
        raise UsageError(f"{path} does not hold a valid {meta['kind']} denoiser ({first})") from None
    return denoiser.eval().requires_grad_(False)


def _check_env(run: Path, meta: dict[str, Any], path: Path) -> None:
    """A denoiser only makes sense in the standardized state space of its own environment."""
    rd = RunDir(run)
    if rd.exists() and rd.config().env_id != meta["env_id"]:
        raise UsageError(f"denoiser {path} was trained for {meta['env_id']}, run {run} is {rd.config().env_id}")
