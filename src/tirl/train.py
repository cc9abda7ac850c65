"""The training loop (paper Algorithm 1): act on T(s), store, update SAC and the transformation.

With PA-ATLA (tirl.agent.atla) the agent acts on, and stores, the adversary's s~ instead of s.

Normalizer statistics update during warm-up and freeze at its end (`norm_freeze="warmup"`, the
default) or a given step, so BDR bins and the VQ codebook live in a fixed frame; `"never"` keeps the
official code's ever-drifting statistics. The VQ codebook is initialised from the standardized
replay states at the first update.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from tirl.agent import atla
from tirl.agent.replay import ReplayBuffer
from tirl.agent.sa import SARegularizer, actor_regularizer, validate_settings
from tirl.agent.sac import SAC
from tirl.allocator import keep_freed_memory
from tirl.device import rng_state, set_rng_state
from tirl.envs import make_env
from tirl.errors import NonFiniteObservation, UsageError
from tirl.normalizer import Normalizer
from tirl.run import RunDir, TrainConfig, agent_state, build_agent, restore

PRECISIONS = ("fp32", "bf16")
CPU = torch.device("cpu")  # the default device (tirl.device)
EVAL_SEED = 12_345  # the official code's evaluation episode seeds: 12345 + i


def validate(config: TrainConfig) -> None:
    """Reject bad settings with one clear line before anything is written."""
    if config.steps < 1:
        raise UsageError(f"--steps must be >= 1, got {config.steps}")
    if config.defense == "bdr" and not config.bin_width > 0:
        raise UsageError(f"--bin-width must be > 0, got {config.bin_width}")
    if config.defense == "vq" and config.codebook_size < 1:
        raise UsageError(f"--codebook-size must be >= 1, got {config.codebook_size}")
    if config.warmup_steps < 0:
        raise UsageError(f"--warmup must be >= 0, got {config.warmup_steps}")
    if config.precision not in PRECISIONS:
        raise UsageError(f"unknown --precision {config.precision!r}; valid: {', '.join(PRECISIONS)}")
    if config.action_range != "env":  # unknown, or bounds that do not contain [-1, 1]: one line
        make_env(config.env_id, action_range=config.action_range).close()
    if config.norm_freeze not in ("warmup", "never") and not config.norm_freeze.isdigit():
        raise UsageError(f"--norm-freeze must be 'warmup', 'never' or a step number, got {config.norm_freeze!r}")
    validate_settings(config.sa_reg, config.sa_eps, config.sa_steps, config.sa_ramp)
    atla.validate_settings(config.atla_steps, config.atla_eps, config.atla_every, config.atla_ramp)


def check_device(config: TrainConfig, device: torch.device) -> None:
    """Refuse what cannot train on device (tirl.device) with one clear line."""
    if config.atla_steps > 0 and device.type != "cpu":
        raise UsageError(f"--pa-atla trains on the CPU only (its adversary attacks each observation there), "
                         f"not --device {device.type}; use --device cpu")


def sa_regularizer(config: TrainConfig) -> SARegularizer | None:
    """The run's SA regularizer (SAC-SA, TIRL + SA), None without --sa-reg; its ramp starts after warm-up."""
    if config.sa_reg == 0:
        return None
    return SARegularizer(config.sa_reg, config.sa_eps, config.warmup_steps, config.sa_ramp, config.sa_steps)


def adversary(config: TrainConfig) -> atla.PAATLA | None:
    """The run's PA-ATLA adversary, None without --pa-atla; first trained at the end of warm-up, where its ramp
    starts."""
    if config.atla_steps == 0:
        return None
    return atla.PAATLA(config.atla_eps, max(config.warmup_steps, 1), config.atla_every, config.atla_steps, config.seed,
                       config.atla_ramp)


def freeze_step(config: TrainConfig) -> float:
    if config.norm_freeze == "warmup":
        return config.warmup_steps
    return math.inf if config.norm_freeze == "never" else int(config.norm_freeze)


def generators(module: torch.nn.Module) -> list[torch.Generator]:
    """The torch generators a module keeps of its own (VQ's init and restart draws): RNG streams
    outside torch's global one that a checkpoint must carry for a resume to continue bitwise."""
    return [v for m in module.modules() for v in vars(m).values() if isinstance(v, torch.Generator)]


def as_batch(x: np.ndarray, device: torch.device | None = None) -> torch.Tensor:
    """numpy (B, ...) -> torch (1, B, ...) on device: the agent's leading ensemble dimension."""
    return torch.as_tensor(x, device=device).unsqueeze(0)


def check_finite(obs: np.ndarray, step: int) -> None:
    if not np.all(np.isfinite(obs)):
        raise NonFiniteObservation(f"environment returned a non-finite observation at step {step}; "
                                   "the last good checkpoint is kept")


def evaluate_policy(agent: SAC, normalizer: Normalizer, env_id: str, episodes: int,
                    action_range: str = "env") -> list[float]:
    """Deterministic returns on the fixed evaluation seeds (no attack)."""
    env = make_env(env_id, action_range=action_range)
    returns = []
    for i in range(episodes):
        obs, _ = env.reset(seed=EVAL_SEED + i)
        total, done = 0.0, False
        while not done:
            a = agent.act(as_batch(normalizer(obs[None]), agent.device), deterministic=True)[0, 0].cpu().numpy()
            obs, r, term, trunc, _ = env.step(a)
            total += float(r)
            done = term or trunc
        returns.append(total)
    env.close()
    return returns


class Trainer:
    """Holds the mutable training state so it can be checkpointed and resumed."""

    def __init__(self, config: TrainConfig, run: RunDir, progress: bool = True,
                 device: torch.device = CPU):
        self.config, self.run, self.progress, self.device = config, run, progress, device
        torch.manual_seed(config.seed)  # before build_agent: --seed sets the initial weights too
        self.agent, self.normalizer = build_agent(config)
        self.agent.to(device)  # (the same parameters, so the optimizer keeps them)
        self.replay = ReplayBuffer(config.replay_size, self.agent.obs_dim, self.agent.act_dim)
        self.env = make_env(config.env_id, seed=config.seed, action_range=config.action_range)
        self.rng = np.random.default_rng(config.seed)
        self.step, self.episodes = 0, 0
        self.recent_returns: deque[float] = deque(maxlen=10)
        self.best_eval = -math.inf
        self.writer = None
        self.sa = sa_regularizer(config)
        self.adversary = adversary(config)

    def state(self) -> dict[str, Any]:
        extra = {} if self.adversary is None else {"atla": self.adversary.state_dict()}
        return {**agent_state(self.agent, self.normalizer),
                "progress": {"step": self.step, "episodes": self.episodes, "best_eval": self.best_eval},
                "rng": {"torch": torch.get_rng_state(), "numpy": self.rng.bit_generator.state,
                        "modules": [g.get_state() for g in generators(self.agent)], **rng_state(self.device)},
                **extra}

    def checkpoint(self) -> None:
        self.run.save_checkpoint(self.step, self.state(), self.replay)

    def resume(self) -> None:
        state, d = self.run.load_state()
        restore(self.agent, self.normalizer, state, self.config)
        self.replay = ReplayBuffer.load(d / "replay.npz")
        progress = state["progress"]
        self.step, self.episodes, self.best_eval = progress["step"], progress["episodes"], progress["best_eval"]
        torch.set_rng_state(state["rng"]["torch"])
        set_rng_state(self.device, state["rng"])
        self.rng.bit_generator.state = state["rng"]["numpy"]
        for g, saved in zip(generators(self.agent), state["rng"].get("modules", []), strict=False):
            g.set_state(saved)  # (checkpoints from before they were saved continue from a fresh stream)
        if self.adversary is not None and "atla" in state:
            self.adversary.load_state_dict(state["atla"], self.agent.obs_dim, self.agent.act_dim)

    def normalize(self, obs: np.ndarray) -> torch.Tensor:
        return as_batch(self.normalizer(obs), self.device)

    def observe(self, obs: np.ndarray) -> np.ndarray:
        """The observation the agent acts on and stores: attacked by the PA-ATLA adversary, if any."""
        return obs if self.adversary is None else self.adversary.observe(self.agent, self.normalizer, obs, self.step)

    def sample(self) -> list[torch.Tensor]:
        obs, act, rew, next_obs, term = self.replay.sample(self.config.sac.batch_size, self.rng)
        return [self.normalize(obs), as_batch(act, self.device), as_batch(rew, self.device), self.normalize(next_obs),
                as_batch(term, self.device)]

    def train(self, stop_at_return: float | None = None) -> dict[str, Any]:
        """Run until config.steps (or until a periodic evaluation reaches stop_at_return)."""
        self.begin()
        reached = False
        try:
            while self.step < self.config.steps and not reached:
                self.interact(self.explore(self.seen))
                if self.step >= self.config.warmup_steps:
                    self.metrics = self.update()
                reached = self.bookkeep(stop_at_return)
        finally:
            self.close()
        return self.summary()

    def begin(self) -> None:
        """Open the TensorBoard writer, the progress bar and the first episode (a start or a resume)."""
        from torch.utils.tensorboard import SummaryWriter

        keep_freed_memory()
        cfg = self.config
        self.writer = SummaryWriter(str(self.run.path / "tb"), purge_step=self.step)
        self.obs, _ = self.env.reset(seed=cfg.seed + self.episodes)
        self.seen = self.observe(self.obs)
        self.ep_return, self.t0, self.start_step, self.metrics = 0.0, time.perf_counter(), self.step, {}
        self.bar = tqdm(total=cfg.steps, initial=self.step, disable=not self.progress, unit="step",
                        dynamic_ncols=True, desc=f"{cfg.env_id} {cfg.defense} s{cfg.seed}")

    def interact(self, action: np.ndarray) -> None:
        """One environment step: store the transition, update the normalizer, start a new episode at an end."""
        next_obs, r, term, trunc, _ = self.env.step(action)
        check_finite(next_obs, self.step)
        seen_next = self.observe(next_obs)
        self.replay.add(self.seen, action, r, seen_next, term)
        self.normalizer.update(self.obs)
        self.ep_return += float(r)
        self.obs, self.seen = next_obs, seen_next
        self.step += 1
        if term or trunc:
            self.episode_done(self.ep_return)
            self.obs, _ = self.env.reset(seed=self.config.seed + self.episodes)
            self.seen = self.observe(self.obs)
            self.ep_return = 0.0
        if self.step >= freeze_step(self.config) and not self.normalizer.frozen:
            self.normalizer.freeze()

    def reads_agent(self) -> bool:
        """Whether this step evaluates or checkpoints the agent."""
        cfg = self.config
        return self.step % cfg.eval_every == 0 or self.step % cfg.checkpoint_every == 0 or self.step == cfg.steps

    def bookkeep(self, stop_at_return: float | None) -> bool:
        """After the update: adversary refresh, logs, evaluation and checkpoint due at this step;
        True once an evaluation reaches stop_at_return (the run then checkpoints and stops)."""
        cfg, reached = self.config, False
        if self.adversary is not None and self.adversary.due(self.step):
            self.adversary.refresh(self.agent, self.normalizer, cfg.env_id, cfg.action_range, self.step)
        if self.step % 1000 == 0:
            self.log(self.metrics, self.bar, time.perf_counter() - self.t0, self.step - self.start_step)
        if self.step % cfg.eval_every == 0 or self.step == cfg.steps:
            reached = self.periodic_eval(stop_at_return)
        if self.step % cfg.checkpoint_every == 0 or self.step == cfg.steps or reached:
            self.checkpoint()
        return reached

    def close(self) -> None:
        self.bar.close()
        self.writer.close()

    def summary(self) -> dict[str, Any]:
        elapsed = time.perf_counter() - self.t0
        return {"steps": self.step, "wall_s": elapsed,
                "steps_per_s": (self.step - self.start_step) / max(elapsed, 1e-9), "best_eval": self.best_eval}

    def explore(self, obs: np.ndarray) -> np.ndarray:
        if self.step < self.config.warmup_steps:
            return self.rng.uniform(-1.0, 1.0, self.agent.act_dim).astype(np.float32)
        return self.agent.act(self.normalize(obs[None]), deterministic=False)[0, 0].cpu().numpy()

    def update(self) -> dict[str, torch.Tensor]:
        return update(self.agent, [self])[0]

    def episode_done(self, ep_return: float) -> None:
        self.episodes += 1
        self.recent_returns.append(ep_return)
        self.writer.add_scalar("train/episode_return", ep_return, self.step)

    def log(self, metrics: dict[str, Any], bar: tqdm, elapsed: float, done: int) -> None:
        for k, v in metrics.items():
            self.writer.add_scalar(k, float(v), self.step)
        sps = done / max(elapsed, 1e-9)
        self.writer.add_scalar("perf/steps_per_s", sps, self.step)
        recent = float(np.mean(self.recent_returns)) if self.recent_returns else float("nan")
        bar.set_postfix(sps=f"{sps:.0f}", ret=f"{recent:.1f}", refresh=False)
        bar.update(self.step - bar.n)

    def periodic_eval(self, stop_at_return: float | None) -> bool:
        cfg = self.config
        returns = evaluate_policy(self.agent, self.normalizer, cfg.env_id, cfg.eval_episodes, cfg.action_range)
        mean = float(np.mean(returns))
        self.best_eval = max(self.best_eval, mean)
        self.writer.add_scalar("eval/return", mean, self.step)
        self.run.log_eval({"step": self.step, "mean": mean, "returns": returns})
        return stop_at_return is not None and mean >= stop_at_return


def update(agent: SAC, members: list[Trainer]) -> list[dict[str, torch.Tensor]]:
    """One SAC update of agent (ensemble member i = members[i]) on a batch from each member's replay, and
    one learning step of each member's own transformation on its slice; each member's metrics."""
    first = members[0]
    if first.step == first.config.warmup_steps or (first.step == 1 and first.config.warmup_steps == 0):
        for m in members:
            m.agent.transform.initialize(m.normalize(m.replay.states())[0])
    s, a, r, s2, term = (torch.cat(parts) for parts in zip(*(m.sample() for m in members)))
    regularizer = actor_regularizer([m.sa for m in members], agent.actor, agent.transform, first.step)
    metrics = agent.update(s, a, r, s2, term, regularizer)
    return [{**{k: v[i] for k, v in metrics.items() if m.sa is not None or k != "loss/actor_reg"},
             **m.agent.transform.learn(x)} for i, (m, x) in enumerate(zip(members, s))]


def start(config: TrainConfig, out: Path | str, progress: bool = True,
          device: torch.device = CPU) -> Trainer:
    """A new run in out (refusing a directory that holds another run), trained on device."""
    out, config = Path(out), config.resolved()
    validate(config)
    check_device(config, device)
    run = RunDir(out)
    if run.exists():
        raise UsageError(f"{out} already holds a run; use --resume {out} or choose another --out")
    if out.exists() and any(out.iterdir()):
        raise UsageError(f"{out} exists and is not empty; choose another --out")
    run.path.mkdir(parents=True, exist_ok=True)
    run.write_config(config)
    return Trainer(config, run, progress, device)


def resume(path: Path, steps: int | None = None, progress: bool = True,
           device: torch.device = CPU) -> Trainer:
    """Continue the run in path from its newest checkpoint (optionally to a new step budget), on device."""
    run = RunDir(path)
    config = run.config()
    if config.origin != "tirl":
        raise UsageError(f"{path} holds a model imported from {config.origin}; tirl cannot continue its training")
    check_device(config, device)
    if steps is not None:
        config = dataclasses.replace(config, steps=steps)
        validate(config)
        run.write_config(config)
    trainer = Trainer(config, run, progress, device)
    if run.latest() is not None:
        trainer.resume()
    return trainer
