"""Evaluation throughput under Min Q (PGD-10) on Hopper-v5: lockstep batch vs one state at a time vs clean.

All loops run the same evaluator (`tirl.evaluation.run_arm`) on an untrained Hopper agent: the batched
one plays all N episodes in lockstep, so each PGD step is one computation over the live episodes;
the baseline plays the episodes one after another, attacking a single state per step; the clean
run plays the same N episodes in lockstep without an attack (performance issue, target 4).

    python bench/eval_throughput.py --episodes 50 --max-steps 1000
"""

from __future__ import annotations

import argparse
import os
import resource
import time

import torch

from tirl.attacks import Victim
from tirl.attacks.pgd import MinQ
from tirl.envs import make_env
from tirl.evaluation import ArmResult, episode_seeds, run_arm
from tirl.presets import preset
from tirl.run import TrainConfig, build_agent

ENV_ID = "Hopper-v5"


def timed(play) -> tuple[list[ArmResult], float]:
    start = time.perf_counter()
    results = play()
    return results, time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--max-steps", type=int, default=1000)
    parser.add_argument("--pgd-steps", type=int, default=10)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--seed", type=int, default=0, help="agent initialisation seed")
    args = parser.parse_args()

    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    agent, normalizer = build_agent(TrainConfig(env_id=ENV_ID).resolved())
    agent.requires_grad_(False)
    normalizer.freeze()
    victim = Victim(agent.actor, agent.critic, agent.transform, threat="gray")
    eps, seeds = preset(ENV_ID).attack_eps, episode_seeds(args.episodes)
    envs = [make_env(ENV_ID) for _ in seeds]

    def attack() -> MinQ:
        return MinQ(eps, steps=args.pgd_steps, seed=0)

    batched, t_batched = timed(lambda: [run_arm(victim, attack(), envs, normalizer, seeds, args.max_steps)])
    clean, t_clean = timed(lambda: [run_arm(victim, None, envs, normalizer, seeds, args.max_steps)])
    single, t_single = timed(lambda: [run_arm(victim, attack(), envs[:1], normalizer, [seed], args.max_steps)
                                      for seed in seeds])
    print(f"{ENV_ID}, Min Q PGD-{args.pgd_steps}, eps {eps}, {args.episodes} episodes (max {args.max_steps} steps), "
          f"{args.threads} thread(s), untrained agent, load average {os.getloadavg()[0]:.1f}")
    print(f"{'loop':<24}{'wall s':>9}{'env steps':>11}{'episodes/s':>12}{'steps/s':>10}")
    rows = {"batched (lockstep)": (batched, t_batched), "one state at a time": (single, t_single),
            "clean (lockstep)": (clean, t_clean)}
    per_step = {}
    for name, (results, wall) in rows.items():
        steps = sum(sum(r.lengths) for r in results)
        per_step[name] = wall / steps
        print(f"{name:<24}{wall:>9.2f}{steps:>11d}{args.episodes / wall:>12.2f}{steps / wall:>10.0f}")
    print(f"speed-up (episodes/s, batched / one at a time): {t_single / t_batched:.1f}x (target >= 10x)")
    print(f"attacked / clean wall time, both batched: {t_batched / t_clean:.2f}x "
          f"(per env step {per_step['batched (lockstep)'] / per_step['clean (lockstep)']:.2f}x; target <= 5x)")
    print(f"peak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB; "
          f"load average at end {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
