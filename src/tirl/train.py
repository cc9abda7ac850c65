"""The training loop (paper Algorithm 1): act on T(s), store, update SAC and the transformation.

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

from tirl.agent.replay import ReplayBuffer
from tirl.agent.sa import SARegularizer, validate_settings
from tirl.agent.sac import SAC
from tirl.envs import make_env
from tirl.errors import NonFiniteObservation, UsageError
from tirl.normalizer import Normalizer
from tirl.run import RunDir, TrainConfig, agent_state, build_agent, restore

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
    if config.norm_freeze not in ("warmup", "never") and not config.norm_freeze.isdigit():
        raise UsageError(f"--norm-freeze must be 'warmup', 'never' or a step number, got {config.norm_freeze!r}")
    validate_settings(config.sa_reg, config.sa_eps, config.sa_steps, config.sa_ramp)


def sa_regularizer(config: TrainConfig) -> SARegularizer | None:
    """The run's SA regularizer (SAC-SA, TIRL + SA), None without --sa-reg; its ramp starts after warm-up."""
    if config.sa_reg == 0:
        return None
    return SARegularizer(config.sa_reg, config.sa_eps, config.warmup_steps, config.sa_ramp, config.sa_steps)


def freeze_step(config: TrainConfig) -> float:
    if config.norm_freeze == "warmup":
        return config.warmup_steps
    return math.inf if config.norm_freeze == "never" else int(config.norm_freeze)


def as_batch(x: np.ndarray) -> torch.Tensor:
    """numpy (B, ...) -> torch (1, B, ...): the agent's leading ensemble dimension."""
    return torch.as_tensor(x).unsqueeze(0)


def check_finite(obs: np.ndarray, step: int) -> None:
    if not np.all(np.isfinite(obs)):
        raise NonFiniteObservation(f"environment returned a non-finite observation at step {step}; "
                                   "the last good checkpoint is kept")


def evaluate_policy(agent: SAC, normalizer: Normalizer, env_id: str, episodes: int) -> list[float]:
    """Deterministic returns on the fixed evaluation seeds (no attack)."""
    env = make_env(env_id)
    returns = []
    for i in range(episodes):
        obs, _ = env.reset(seed=EVAL_SEED + i)
        total, done = 0.0, False
        while not done:
            a = agent.act(as_batch(normalizer(obs[None])), deterministic=True)[0, 0].numpy()
            obs, r, term, trunc, _ = env.step(a)
            total += float(r)
            done = term or trunc
        returns.append(total)
    env.close()
    return returns


class Trainer:
    """Holds the mutable training state so it can be checkpointed and resumed."""

    def __init__(self, config: TrainConfig, run: RunDir, progress: bool = True):
        self.config, self.run, self.progress = config, run, progress
        torch.manual_seed(config.seed)  # before build_agent: --seed sets the initial weights too
        self.agent, self.normalizer = build_agent(config)
        self.replay = ReplayBuffer(config.replay_size, self.agent.obs_dim, self.agent.act_dim)
        self.env = make_env(config.env_id, seed=config.seed)
        self.rng = np.random.default_rng(config.seed)
        self.step, self.episodes = 0, 0
        self.recent_returns: deque[float] = deque(maxlen=10)
        self.best_eval = -math.inf
        self.writer = None
        self.sa = sa_regularizer(config)

    def state(self) -> dict[str, Any]:
        return {**agent_state(self.agent, self.normalizer),
                "progress": {"step": self.step, "episodes": self.episodes, "best_eval": self.best_eval},
                "rng": {"torch": torch.get_rng_state(), "numpy": self.rng.bit_generator.state}}

    def checkpoint(self) -> None:
        self.run.save_checkpoint(self.step, self.state(), self.replay)

    def resume(self) -> None:
        state, d = self.run.load_state()
        restore(self.agent, self.normalizer, state, self.config)
        self.replay = ReplayBuffer.load(d / "replay.npz")
        progress = state["progress"]
        self.step, self.episodes, self.best_eval = progress["step"], progress["episodes"], progress["best_eval"]
        torch.set_rng_state(state["rng"]["torch"])
        self.rng.bit_generator.state = state["rng"]["numpy"]

    def normalize(self, obs: np.ndarray) -> torch.Tensor:
        return as_batch(self.normalizer(obs))

    def sample(self) -> list[torch.Tensor]:
        obs, act, rew, next_obs, term = self.replay.sample(self.config.sac.batch_size, self.rng)
        return [self.normalize(obs), as_batch(act), as_batch(rew), self.normalize(next_obs), as_batch(term)]

    def train(self, stop_at_return: float | None = None) -> dict[str, Any]:
        """Run until config.steps (or until a periodic evaluation reaches stop_at_return)."""
        from torch.utils.tensorboard import SummaryWriter

        cfg = self.config
        self.writer = SummaryWriter(str(self.run.path / "tb"), purge_step=self.step)
        obs, _ = self.env.reset(seed=cfg.seed + self.episodes)
        ep_return, t0, start = 0.0, time.perf_counter(), self.step
        bar = tqdm(total=cfg.steps, initial=self.step, disable=not self.progress, unit="step",
                   dynamic_ncols=True, desc=f"{cfg.env_id} {cfg.defense}")
        metrics: dict[str, torch.Tensor] = {}
        reached = False
        try:
            while self.step < cfg.steps and not reached:
                action = self.explore(obs)
                next_obs, r, term, trunc, _ = self.env.step(action)
                check_finite(next_obs, self.step)
                self.replay.add(obs, action, r, next_obs, term)
                self.normalizer.update(obs)
                ep_return += float(r)
                obs = next_obs
                self.step += 1
                if term or trunc:
                    self.episode_done(ep_return)
                    obs, _ = self.env.reset(seed=cfg.seed + self.episodes)
                    ep_return = 0.0
                if self.step >= freeze_step(cfg) and not self.normalizer.frozen:
                    self.normalizer.freeze()
                if self.step >= cfg.warmup_steps:
                    metrics = self.update()
                if self.step % 1000 == 0:
                    self.log(metrics, bar, time.perf_counter() - t0, self.step - start)
                if self.step % cfg.eval_every == 0 or self.step == cfg.steps:
                    reached = self.periodic_eval(stop_at_return)
                if self.step % cfg.checkpoint_every == 0 or self.step == cfg.steps or reached:
                    self.checkpoint()
        finally:
            bar.close()
            self.writer.close()
        elapsed = time.perf_counter() - t0
        return {"steps": self.step, "wall_s": elapsed, "steps_per_s": (self.step - start) / max(elapsed, 1e-9),
                "best_eval": self.best_eval}

    def explore(self, obs: np.ndarray) -> np.ndarray:
        if self.step < self.config.warmup_steps:
            return self.rng.uniform(-1.0, 1.0, self.agent.act_dim).astype(np.float32)
        return self.agent.act(self.normalize(obs[None]), deterministic=False)[0, 0].numpy()

    def update(self) -> dict[str, torch.Tensor]:
        transform = self.agent.transform
        if self.step == self.config.warmup_steps or (self.step == 1 and self.config.warmup_steps == 0):
            transform.initialize(self.normalize(self.replay.states())[0])
        s, a, r, s2, term = self.sample()
        regularizer = None if self.sa is None else self.sa.at(self.agent.actor, transform, self.step)
        metrics = self.agent.update(s, a, r, s2, term, regularizer)
        metrics.update(transform.learn(s[0]))
        return metrics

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
        returns = evaluate_policy(self.agent, self.normalizer, self.config.env_id, self.config.eval_episodes)
        mean = float(np.mean(returns))
        self.best_eval = max(self.best_eval, mean)
        self.writer.add_scalar("eval/return", mean, self.step)
        self.run.log_eval({"step": self.step, "mean": mean, "returns": returns})
        return stop_at_return is not None and mean >= stop_at_return


def start(config: TrainConfig, out: Path, progress: bool = True) -> Trainer:
    """A new run in out (refusing a directory that holds another run)."""
    config = config.resolved()
    validate(config)
    run = RunDir(out)
    if run.exists():
        raise UsageError(f"{out} already holds a run; use --resume {out} or choose another --out")
    if out.exists() and any(out.iterdir()):
        raise UsageError(f"{out} exists and is not empty; choose another --out")
    run.path.mkdir(parents=True, exist_ok=True)
    run.write_config(config)
    return Trainer(config, run, progress)


def resume(path: Path, steps: int | None = None, progress: bool = True) -> Trainer:
    """Continue the run in path from its newest checkpoint (optionally to a new step budget)."""
    run = RunDir(path)
    config = run.config()
    if config.origin != "tirl":
        raise UsageError(f"{path} holds a model imported from {config.origin}; tirl cannot continue its training")
    if steps is not None:
        config = dataclasses.replace(config, steps=steps)
        validate(config)
        run.write_config(config)
    trainer = Trainer(config, run, progress)
    if run.latest() is not None:
        trainer.resume()
    return trainer
