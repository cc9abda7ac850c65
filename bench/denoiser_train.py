"""Wall time of `tirl denoiser train` (perturbation generation included) on N replay states.

It prints wall and process CPU time (the CPU time tells an oversubscribed machine apart).
Without --run it builds a throwaway run: an untrained SAC agent (the attack costs the same as on a
trained one) and a replay buffer of N uniform-random-policy transitions, normalizer fitted on them.

    python bench/denoiser_train.py --states 100000 --kind ae
    python bench/denoiser_train.py --run runs/Hopper-v5-none-s0 --states 100000
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from tirl.agent.replay import ReplayBuffer
from tirl.denoiser import DEFAULT_EPOCHS, REFRESH_EVERY, DenoiserConfig, train_denoiser
from tirl.envs import make_env
from tirl.run import RunDir, TrainConfig, agent_state, build_agent


def random_policy_run(env_id: str, n: int, out: Path, seed: int = 0) -> Path:
    """A run directory holding an untrained agent and n random-policy transitions."""
    config = TrainConfig(env_id=env_id, steps=n, warmup_steps=n, replay_size=n, seed=seed).resolved()
    agent, normalizer = build_agent(config)
    env, rng = make_env(env_id, seed=seed), np.random.default_rng(seed)
    replay = ReplayBuffer(n, agent.obs_dim, agent.act_dim)
    obs, _ = env.reset(seed=seed)
    for _ in range(n):
        action = rng.uniform(-1, 1, agent.act_dim).astype(np.float32)
        next_obs, r, term, trunc, _ = env.step(action)
        replay.add(obs, action, r, next_obs, term)
        normalizer.update(obs)
        obs = env.reset()[0] if term or trunc else next_obs
    normalizer.freeze()
    run = RunDir(out)
    run.write_config(config)
    run.save_checkpoint(n, agent_state(agent, normalizer), replay)
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--run", type=Path, help="a trained run (default: a throwaway random-policy run)")
    p.add_argument("--env", default="Hopper-v5", help="environment of the throwaway run")
    p.add_argument("--states", type=int, default=100_000)
    p.add_argument("--kind", default="ae")
    p.add_argument("--attack", default="min-q")
    p.add_argument("--epochs", type=int, default=DEFAULT_EPOCHS)
    p.add_argument("--refresh-every", type=int, default=REFRESH_EVERY)
    p.add_argument("--threads", type=int, default=2)
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    with tempfile.TemporaryDirectory() as tmp:
        run = args.run
        if run is None:
            t = time.perf_counter()
            run = random_policy_run(args.env, args.states + 2000, Path(tmp) / "run")
            print(f"built random-policy run in {time.perf_counter() - t:.1f} s", file=sys.stderr)
        config = DenoiserConfig(kind=args.kind, attack=args.attack, epochs=args.epochs,
                                refresh_every=args.refresh_every, max_states=args.states)
        t, cpu = time.perf_counter(), time.process_time()
        result = train_denoiser(run, config, out=Path(tmp) / f"{args.kind}.pt")
        wall, cpu = time.perf_counter() - t, time.process_time() - cpu
        if args.run is None:
            run = Path("<random-policy run>")
    summary = {"run": str(run), "kind": args.kind, "attack": args.attack, "epochs": args.epochs,
               "refresh_every": args.refresh_every, "threads": args.threads,
               "train_states": result.metrics["train_states"], "wall_s": round(wall, 2), "cpu_s": round(cpu, 2),
               "load_avg_1min": os.getloadavg()[0],
               "train": result.metrics["train"], "heldout": result.metrics["heldout"]}
    print(json.dumps(summary))
    print(f"denoiser training on {summary['train_states']} states: {wall:.1f} s wall, {cpu:.1f} s CPU "
          f"({args.epochs} epochs, perturbed set refreshed every {args.refresh_every}; "
          f"load average {summary['load_avg_1min']:.1f} on {os.cpu_count()} CPUs)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
