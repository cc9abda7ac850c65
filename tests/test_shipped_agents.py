"""The shipped agents under agents/: each loads weights-only and plays a clean episode as recorded."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from conftest import LEARNED, PENDULUM
from tirl.checkpoint import read_json
from tirl.run import build_agent, load_agent
from tirl.train import EVAL_SEED, evaluate_policy

AGENTS = Path(__file__).parents[1] / "agents"
SHIPPED = sorted(p for p in AGENTS.glob("*/*") if (p / "config.json").is_file() and (p / "checkpoints").is_dir())


def recorded_return(run: Path) -> float:
    """The first episode's return (seed EVAL_SEED) of the evaluation logged at the shipped checkpoint's step."""
    step = read_json(run / "checkpoints" / "latest.json")["step"]
    evals = [json.loads(line) for line in (run / "evals.jsonl").read_text().splitlines()]
    return next(e["returns"][0] for e in reversed(evals) if e["step"] == step)


def test_every_demo_method_is_shipped() -> None:
    """The discovery below finds the agents `tirl demo` uses (so an empty glob cannot pass for a green run)."""
    assert {f"{PENDULUM}/{m}" for m in ("sac", "bdr", "vq")} <= {str(p.relative_to(AGENTS)) for p in SHIPPED}


@pytest.mark.usefixtures("one_thread")
@pytest.mark.parametrize("run", SHIPPED, ids=[str(p.relative_to(AGENTS)) for p in SHIPPED])
def test_shipped_agent_loads_weights_only_and_plays_its_recorded_clean_episode(run: Path,
                                                                               weights_only_flags) -> None:
    files = sorted(run.rglob("*.pt"))
    for f in files:  # every shipped torch file, the cached attackers and denoisers too: no pickled code
        torch.load(f, map_location="cpu", weights_only=True)
    weights_only_flags.clear()
    agent, normalizer, config = load_agent(run)
    assert weights_only_flags and all(w is True for w in weights_only_flags)  # the project's loader, too
    [played] = evaluate_policy(agent, normalizer, config.env_id, 1, config.action_range)  # seed EVAL_SEED
    assert played == pytest.approx(recorded_return(run), rel=1e-4)  # these are the weights that were evaluated
    torch.manual_seed(0)
    untrained, _ = build_agent(config)
    [fresh] = evaluate_policy(untrained.eval(), normalizer, config.env_id, 1, config.action_range)
    assert played > fresh, (played, fresh, EVAL_SEED)
    if config.env_id == PENDULUM:  # balances to the cap, where the untrained network drops the pole at once
        assert played >= LEARNED > 20 * fresh, (played, fresh)
