"""tirl: Transformed Input-robust Reinforcement Learning.

Data flows one way: env -> normalizer -> (attack) -> transform -> actor -> env.

The Python API (tirl.api) is imported on first use, so `import tirl` stays cheap:

    agent = tirl.load("agents/InvertedPendulum-v5/vq")
    action = agent.predict(obs)
    res = tirl.evaluate(agent, attacks=["min-q"], episodes=10)
    print(res.table())
"""

from __future__ import annotations

import importlib
import sys
import types
from typing import Any

__version__ = "0.1.0"
__all__ = ["Agent", "Results", "__version__", "evaluate", "load"]
_API = ("Agent", "Results", "load")


def __getattr__(name: str) -> Any:
    """tirl.load, tirl.Agent, tirl.Results from tirl.api (torch is imported then)."""
    if name in _API:
        from tirl import api

        return getattr(api, name)
    raise AttributeError(f"module 'tirl' has no attribute {name!r}")


class _EvaluateModule(types.ModuleType):
    """The module tirl.evaluate (the evaluator), which called is tirl.api.evaluate: tirl.evaluate(agent, ...)."""

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        from tirl.api import evaluate

        return evaluate(*args, **kwargs)


class _Package(types.ModuleType):
    """tirl itself: its attribute `evaluate` is the submodule made callable, however it was first imported."""

    @property
    def evaluate(self) -> _EvaluateModule:
        if "_evaluate" not in self.__dict__:
            importlib.import_module("tirl.evaluate")  # importing it sets the attribute (below)
        return self.__dict__["_evaluate"]

    @evaluate.setter
    def evaluate(self, module: types.ModuleType) -> None:
        module.__class__ = _EvaluateModule
        self.__dict__["_evaluate"] = module


sys.modules[__name__].__class__ = _Package
