"""Training runs: learning, checkpoints, resume, crash-safe files and bad input."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from conftest import LEARNED, PENDULUM, pendulum_config
from tirl.cli import main
from tirl.errors import UsageError
from tirl.normalizer import Normalizer
from tirl.run import RunDir, TrainConfig, load_agent
from tirl.train import evaluate_policy, resume, start


def tiny(defense: str = "none", steps: int = 300, **kw) -> TrainConfig:
    settings = dict(warmup_steps=100, codebook_size=64, eval_every=10**9, checkpoint_every=100, eval_episodes=1)
    return TrainConfig(env_id=PENDULUM, defense=defense, steps=steps, **{**settings, **kw})


@pytest.mark.slow
def test_vq_agent_learns_pendulum(trained_pendulum) -> None:
    """Issue acceptance: --defense vq reaches mean deterministic return >= 950 within 30,000 steps."""
    run = trained_pendulum("vq")
    evals = [json.loads(line) for line in (run / "evals.jsonl").read_text().splitlines()]
    assert max(e["mean"] for e in evals) >= LEARNED
    assert evals[-1]["step"] <= pendulum_config("vq").steps
    agent, normalizer, _ = load_agent(run)
    reloaded = evaluate_policy(agent, normalizer, PENDULUM, len(evals[-1]["returns"]))
    assert reloaded == evals[-1]["returns"] and np.mean(reloaded) >= LEARNED  # the saved agent is the one that learned


@pytest.mark.parametrize("defense", ["none", "bdr", "vq"])
def test_checkpoint_round_trip(tmp_path: Path, defense: str) -> None:
    trainer = start(tiny(defense), tmp_path / "run", progress=False)
    trainer.train()
    agent, normalizer, config = load_agent(tmp_path / "run")
    assert config.defense == defense and normalizer.frozen
    s = torch.randn(1, 9, agent.obs_dim)
    assert torch.equal(agent.act(s, True), trainer.agent.act(s, True))
    assert np.array_equal(normalizer.mean, trainer.normalizer.mean)


def test_resume_continues_from_checkpoint(tmp_path: Path) -> None:
    """A run stopped at 200 steps resumes with its replay, step count and RNG state, and finishes."""
    first = start(tiny(steps=200, checkpoint_every=200), tmp_path / "b", progress=False)
    first.train()
    second = resume(tmp_path / "b", steps=300, progress=False)
    assert second.step == 200 and second.replay.size == 200
    second.train()
    assert second.step == 300
    assert RunDir(tmp_path / "b").config().steps == 300 and second.replay.size == 300
    assert np.array_equal(second.replay.obs[:200], first.replay.obs[:200])


def test_checkpoint_keeps_only_complete_latest(tmp_path: Path) -> None:
    trainer = start(tiny(steps=300), tmp_path / "run", progress=False)
    trainer.train()
    ckpts = list((tmp_path / "run" / "checkpoints").glob("step_*"))
    assert [c.name for c in ckpts] == ["step_0000000300"]
    assert not list((tmp_path / "run").rglob("*.tmp"))


def test_corrupted_checkpoint_is_detected(tmp_path: Path) -> None:
    start(tiny(), tmp_path / "run", progress=False).train()
    agent_file = RunDir(tmp_path / "run").latest() / "agent.pt"
    data = agent_file.read_bytes()
    agent_file.write_bytes(data[: len(data) // 2])
    with pytest.raises(UsageError, match="corrupted or truncated"):
        load_agent(tmp_path / "run")


def test_normalizer_freezes_after_warmup(tmp_path: Path) -> None:
    trainer = start(tiny(steps=200), tmp_path / "run", progress=False)
    trainer.train()
    assert trainer.normalizer.frozen and trainer.normalizer.count == 100
    never = start(tiny(steps=200, norm_freeze="never"), tmp_path / "never", progress=False)
    never.train()
    assert not never.normalizer.frozen and never.normalizer.count == 200


def test_normalizer_matches_numpy_moments() -> None:
    rng = np.random.default_rng(0)
    x = rng.normal(3.0, 2.0, size=(1000, 4))
    n = Normalizer(4)
    for chunk in np.array_split(x, 7):
        n.update(chunk)
    assert np.allclose(n.mean, x.mean(0)) and np.allclose(n.std, x.std(0))
    n.freeze()
    n.update(x + 100)
    assert np.allclose(n.mean, x.mean(0))
    z = n(x)
    assert np.allclose(n.unnormalize(z), x, atol=1e-4)


def test_nan_observation_stops_with_message(tmp_path: Path, monkeypatch) -> None:
    trainer = start(tiny(steps=300), tmp_path / "run", progress=False)
    real_step = trainer.env.step

    def poisoned(action):
        obs, r, term, trunc, info = real_step(action)
        if trainer.step == 150:
            obs = obs * np.nan
        return obs, r, term, trunc, info

    monkeypatch.setattr(trainer.env, "step", poisoned)
    with pytest.raises(UsageError, match="step 150"):
        trainer.train()
    assert RunDir(tmp_path / "run").latest().name == "step_0000000100"
    load_agent(tmp_path / "run")


def cli(args: list[str], capsys) -> tuple[int, str]:
    code = main(args)
    return code, capsys.readouterr().err.strip()


@pytest.mark.parametrize("args,message", [
    (["--env", "Pong-v5"], "unknown environment"),
    (["--defense", "jpeg"], "unknown defense"),
    (["--defense", "bdr", "--bin-width", "0"], "--bin-width"),
    (["--defense", "bdr", "--bin-width", "-0.1"], "--bin-width"),
    (["--defense", "vq", "--codebook-size", "0"], "codebook-size"),
    (["--steps", "0"], "--steps"),
    (["--norm-freeze", "sometimes"], "--norm-freeze"),
    (["--action-range", "full"], "unknown --action-range 'full'; valid: env, unit"),
])
def test_cli_bad_input(tmp_path: Path, capsys, args: list[str], message: str) -> None:
    code, err = cli(["train", "--out", str(tmp_path / "r"), "--no-progress", *args], capsys)
    assert code == 2 and message in err and len(err.splitlines()) == 1
    assert not (tmp_path / "r").exists()


def test_cli_refuses_existing_run_and_keeps_it(tmp_path: Path, capsys) -> None:
    start(tiny(), tmp_path / "run", progress=False).train()
    before = (tmp_path / "run" / "config.json").read_bytes()
    code, err = cli(["train", "--out", str(tmp_path / "run"), "--steps", "10", "--no-progress"], capsys)
    assert code == 2 and "already holds a run" in err
    assert (tmp_path / "run" / "config.json").read_bytes() == before


def test_checkpoint_for_other_defense_is_refused(tmp_path: Path) -> None:
    start(tiny("none"), tmp_path / "run", progress=False).train()
    config_path = tmp_path / "run" / "config.json"
    config = json.loads(config_path.read_text())
    config["defense"] = "vq"
    config_path.write_text(json.dumps(config))
    with pytest.raises(UsageError, match="does not match"):
        load_agent(tmp_path / "run")


def test_pickle_payload_is_refused(tmp_path: Path) -> None:
    """A checkpoint carrying arbitrary code is rejected by the weights-only loader."""
    from tirl.checkpoint import load_torch

    class Evil:
        def __reduce__(self):
            return (Path.touch, (tmp_path / "pwned",))

    torch.save({"x": Evil()}, tmp_path / "evil.pt")
    with pytest.raises(UsageError, match="not a safe tirl checkpoint"):
        load_torch(tmp_path / "evil.pt")
    assert not (tmp_path / "pwned").exists()


def test_config_round_trip() -> None:
    config = tiny("vq").resolved()
    assert TrainConfig.from_json(json.loads(json.dumps(config.to_json()))) == config
    with pytest.raises(UsageError, match="unknown keys"):
        TrainConfig.from_json({**config.to_json(), "typo": 1})
    assert dataclasses.replace(config, steps=None).resolved().steps == 200_000
