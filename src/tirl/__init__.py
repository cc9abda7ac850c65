"""tirl: Transformed Input-robust Reinforcement Learning.

Data flows one way: env -> normalizer -> (attack) -> transform -> actor -> env.

The Python API (tirl.api) is imported on first use, so `import tirl` stays cheap:

    agent = tirl.load("agents/InvertedPendulum-v5/vq")
    action = agent.predict(obs)
    res = tirl.evaluate(agent, attacks=["min-q"], episodes=10)
    print(res.table())
"""

from __future__ import annotations

from typing import Any

__version__ = "0.1.0"
__all__ = ["Agent", "Results", "__version__", "evaluate", "load"]
_API = ("Agent", "Results", "evaluate", "load")


def __getattr__(name: str) -> Any:
    """tirl.load, tirl.evaluate, tirl.Agent, tirl.Results from tirl.api (torch is imported then)."""
    if name in _API:
        from tirl import api

        return getattr(api, name)
    raise AttributeError(f"module 'tirl' has no attribute {name!r}")
