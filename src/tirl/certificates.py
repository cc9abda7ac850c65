"""Certified steps of a trained run: how often its action provably cannot change along clean episodes.

The agent plays clean deterministic episodes on the evaluation seeds (12345 + i, as `tirl evaluate`),
in lockstep; at every step the exact certificate (tirl.certify) of the agent's own T decides whether
any state in the eps-ball could change T(s), and the largest certified eps of each state is kept.
`tirl certify` prints the result; a grid's certification jobs store it in the results database.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any, Iterator

if TYPE_CHECKING:  # the CLI imports this module torch-free
    import torch

QUANTILES = (0.0, 0.05, 0.25, 0.5, 0.75, 0.95, 1.0)


def clean_states(agent, normalizer, env_id: str, seeds: list[int], max_steps: int | None,
                 action_range: str = "env") -> Iterator:
    """Standardized states (live episodes, D) of each lockstep step; the agent acts tanh(mu(T(s)))."""
    import numpy as np
    import torch

    from tirl.envs import make_env

    envs = [make_env(env_id, action_range=action_range) for _ in seeds]
    try:
        obs = [env.reset(seed=seed)[0] for env, seed in zip(envs, seeds)]
        live, lengths = list(range(len(seeds))), [0] * len(seeds)
        while live:
            s = torch.as_tensor(normalizer(np.stack([obs[i] for i in live])), device=agent.device)
            yield s
            actions = agent.act(s.unsqueeze(0), deterministic=True)[0]
            still = []
            for j, i in enumerate(live):
                obs[i], _, terminated, truncated, _ = envs[i].step(actions[j].cpu().numpy())
                lengths[i] += 1
                if not (terminated or truncated or (max_steps is not None and lengths[i] >= max_steps)):
                    still.append(i)
            live = still
    finally:
        for env in envs:
            env.close()


def certify_run(run: Path, eps: float | None, episodes: int, seed: int, max_steps: int | None,
                device: torch.device | None = None) -> dict[str, Any]:
    """The certified-step fraction at eps and the quantiles of the per-state certified radius (on device)."""
    import numpy as np
    import torch

    from tirl.certify import certifiable, certified, certified_radius
    from tirl.evaluation import episode_seeds, load_run
    from tirl.presets import preset

    agent, normalizer, config, transform = load_run(run, None, device)
    eps = preset(config.env_id).attack_eps if eps is None else eps
    result: dict[str, Any] = {"run": str(run), "env_id": config.env_id, "defense": config.defense, "eps": eps,
                              "episodes": episodes, "steps": 0, "certified": None, "certified_steps": None,
                              "radius": None}
    if not certifiable(transform):
        return result
    n_certified, radii = 0, []
    for s in clean_states(agent, normalizer, config.env_id, episode_seeds(episodes, seed), max_steps,
                          config.action_range):
        n_certified += int(certified(transform, s, eps).sum())
        radii.append(certified_radius(transform, s))
    radii = torch.cat(radii).double().cpu().numpy()
    result.update(steps=len(radii), certified=n_certified / len(radii), certified_steps=n_certified,
                  radius={"mean": float(radii.mean()),
                          "quantiles": {f"{q:g}": float(np.quantile(radii, q)) for q in QUANTILES}})
    return result
