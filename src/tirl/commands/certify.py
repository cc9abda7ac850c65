"""`tirl certify`: how often a BDR/VQ agent's action provably cannot change along its clean trajectories.

The agent plays clean deterministic episodes on the evaluation seeds (12345 + i, as `tirl evaluate`),
in lockstep; at every step the exact certificate (tirl.certify) of the agent's own T decides whether
any state in the eps-ball could change T(s), and the largest certified eps of each state is kept.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any, Iterator

from tirl.errors import UsageError
from tirl.train import EVAL_SEED

QUANTILES = (0.0, 0.05, 0.25, 0.5, 0.75, 0.95, 1.0)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("certify", help="certified-step fraction and certified radii of a BDR/VQ agent, clean episodes")
    p.add_argument("run", type=Path, metavar="RUN", help="a run directory")
    p.add_argument("--eps", type=float, help="l_inf budget in std units (default: the environment preset's)")
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--seed", type=int, default=EVAL_SEED, help="episode i uses seed + i")
    p.add_argument("--max-steps", type=int, help="cap on episode length (default: the environment's)")
    p.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(func=cmd_certify)


def validate(args: argparse.Namespace) -> None:
    if args.eps is not None and not 0 <= args.eps < math.inf:
        raise UsageError(f"--eps must be a finite number >= 0, got {args.eps}")
    if args.episodes < 1:
        raise UsageError(f"--episodes must be >= 1, got {args.episodes}")
    if args.max_steps is not None and args.max_steps < 1:
        raise UsageError(f"--max-steps must be >= 1, got {args.max_steps}")


def clean_states(agent, normalizer, env_id: str, seeds: list[int], max_steps: int | None) -> Iterator:
    """Standardized states (live episodes, D) of each lockstep step; the agent acts tanh(mu(T(s)))."""
    import numpy as np
    import torch

    from tirl.envs import make_env

    envs = [make_env(env_id) for _ in seeds]
    try:
        obs = [env.reset(seed=seed)[0] for env, seed in zip(envs, seeds)]
        live, lengths = list(range(len(seeds))), [0] * len(seeds)
        while live:
            s = torch.as_tensor(normalizer(np.stack([obs[i] for i in live])))
            yield s
            actions = agent.act(s.unsqueeze(0), deterministic=True)[0]
            still = []
            for j, i in enumerate(live):
                obs[i], _, terminated, truncated, _ = envs[i].step(actions[j].numpy())
                lengths[i] += 1
                if not (terminated or truncated or (max_steps is not None and lengths[i] >= max_steps)):
                    still.append(i)
            live = still
    finally:
        for env in envs:
            env.close()


def certify_run(run: Path, eps: float | None, episodes: int, seed: int, max_steps: int | None) -> dict[str, Any]:
    """The certified-step fraction at eps and the quantiles of the per-state certified radius."""
    import numpy as np
    import torch

    from tirl.certify import certifiable, certified, certified_radius
    from tirl.evaluate import episode_seeds, load_run
    from tirl.presets import preset

    agent, normalizer, config, transform = load_run(run, None)
    eps = preset(config.env_id).attack_eps if eps is None else eps
    result: dict[str, Any] = {"run": str(run), "env_id": config.env_id, "defense": config.defense, "eps": eps,
                              "episodes": episodes, "steps": 0, "certified": None, "certified_steps": None,
                              "radius": None}
    if not certifiable(transform):
        return result
    n_certified, radii = 0, []
    for s in clean_states(agent, normalizer, config.env_id, episode_seeds(episodes, seed), max_steps):
        n_certified += int(certified(transform, s, eps).sum())
        radii.append(certified_radius(transform, s))
    radii = torch.cat(radii).double().numpy()
    result.update(steps=len(radii), certified=n_certified / len(radii), certified_steps=n_certified,
                  radius={"mean": float(radii.mean()),
                          "quantiles": {f"{q:g}": float(np.quantile(radii, q)) for q in QUANTILES}})
    return result


def render(result: dict[str, Any]) -> str:
    head = f"{Path(result['run']).name} ({result['env_id']}, T = {result['defense']}), eps = {result['eps']:g}"
    if result["certified"] is None:
        return f"{head}\ncertified steps: n/a (T = {result['defense']} has no certificate; certifiable: bdr, vq)"
    quantiles = "  ".join(f"q{float(q):g} {v:.4g}" for q, v in result["radius"]["quantiles"].items())
    return (f"{head}, {result['episodes']} episodes, {result['steps']} steps\n"
            f"certified steps: {result['certified']:.1%} ({result['certified_steps']} / {result['steps']})\n"
            f"largest certified eps per state: {quantiles}  mean {result['radius']['mean']:.4g}")


def cmd_certify(args: argparse.Namespace) -> int:
    import torch

    validate(args)
    torch.set_num_threads(args.threads)
    result = certify_run(args.run, args.eps, args.episodes, args.seed, args.max_steps)
    print(json.dumps(result, indent=2) if args.json else render(result))
    return 0
