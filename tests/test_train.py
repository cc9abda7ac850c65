"""Training runs: learning, checkpoints, resume, crash-safe files and bad input."""

from __future__ import annotations

import copy
import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from conftest import LEARNED, PENDULUM, checkpoint_return, pendulum_config, same_state
from tirl.agent import atla
from tirl.agent.sac import SAC, SACConfig
from tirl.attacks.paad import Director, DirectorConfig
from tirl.checkpoint import load_torch
from tirl.cli import main
from tirl.errors import UsageError
from tirl.normalizer import Normalizer
from tirl.run import RunDir, TrainConfig, load_agent
from tirl.train import Trainer, evaluate_policy, resume, start
from tirl.transforms import Identity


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


def test_the_fixture_bar_scores_the_checkpointed_agent(tmp_path: Path) -> None:
    """The shared fixtures' learning bar reads the evaluation of the agent the checkpoint holds, not the best one."""
    trainer = start(tiny(steps=300, eval_every=100, eval_episodes=2), tmp_path / "run", progress=False)
    trainer.train()
    evals = [json.loads(line) for line in (tmp_path / "run" / "evals.jsonl").read_text().splitlines()]
    assert [e["step"] for e in evals] == [100, 200, 300]
    assert checkpoint_return(tmp_path / "run") == evals[-1]["mean"] < LEARNED  # 300 steps do not balance


@pytest.mark.parametrize("defense", ["none", "bdr", "vq"])
def test_checkpoint_round_trip(tmp_path: Path, defense: str) -> None:
    trainer = start(tiny(defense), tmp_path / "run", progress=False)
    trainer.train()
    agent, normalizer, config = load_agent(tmp_path / "run")
    assert config.defense == defense and normalizer.frozen
    s = torch.randn(1, 9, agent.obs_dim)
    assert torch.equal(agent.act(s, True), trainer.agent.act(s, True))
    assert np.array_equal(normalizer.mean, trainer.normalizer.mean)


def snapshot(trainer: Trainer) -> dict:
    """Everything a run continues from: weights (critic targets, log alpha, codebook and its counts
    included), Adam state, normalizer, progress, every RNG stream (torch, numpy, the codebook's) and replay."""
    replay = {k: v[: trainer.replay.size] if isinstance(v, np.ndarray) else v for k, v in vars(trainer.replay).items()}
    return copy.deepcopy({**trainer.state(), "replay": replay})


# Reacher-v5 episodes always last 50 steps, so a checkpoint at a multiple of 50 falls on an episode
# boundary and a resumed run can be compared with the uninterrupted one bit for bit (README: resume
# starts a fresh episode). K = 512 > the 100 warm-up states: many dead codewords, restarted (by the
# codebook's own generator) after the checkpoint.
def reacher(defense: str, steps: int, **kw) -> TrainConfig:
    return TrainConfig(env_id="Reacher-v5", defense=defense, steps=steps, warmup_steps=100, bin_width=0.4,
                       codebook_size=512, eval_every=10**9, checkpoint_every=200, eval_episodes=1, replay_size=1000,
                       sac=SACConfig(hidden=(32, 32), batch_size=32), **kw)


@pytest.mark.usefixtures("one_thread")
@pytest.mark.parametrize("defense, kw", [("none", {"norm_freeze": "never"}),
                                        ("bdr", {"sa_reg": 0.5, "sa_ramp": 50}),  # a fixed ramp, not one from steps
                                        ("vq", {})], ids=["sac-never-frozen", "bdr+sa", "vq"])
def test_resume_restores_every_state_and_continues_as_the_uninterrupted_run(tmp_path: Path, defense: str,
                                                                             kw: dict) -> None:
    full = start(reacher(defense, 400, **kw), tmp_path / "full", progress=False)
    full.train()
    uninterrupted = snapshot(full)
    part = start(reacher(defense, 200, **kw), tmp_path / "part", progress=False)
    part.train()
    at_checkpoint = snapshot(part)
    resumed = resume(tmp_path / "part", steps=400, progress=False)
    same_state(snapshot(resumed), at_checkpoint)  # weights, Adam, alpha, normalizer, codebook, RNG, replay
    compared = at_checkpoint["model"].keys()
    assert "log_alpha" in compared and any(k.startswith("critic_target.") for k in compared)
    assert ("transform.codebook" in compared) == (defense == "vq") and at_checkpoint["optimizer"]["state"]
    resumed.train()
    after = snapshot(resumed)
    same_state(after, uninterrupted)
    assert not torch.equal(after["model"]["log_alpha"], at_checkpoint["model"]["log_alpha"])  # it trained on
    if defense == "vq":
        assert not torch.equal(after["model"]["transform.codebook"], at_checkpoint["model"]["transform.codebook"])
        assert not torch.equal(after["rng"]["modules"][0], at_checkpoint["rng"]["modules"][0])  # restarts drew
    if defense == "none":
        assert after["normalizer"]["count"].item() == 400  # never frozen: it kept learning after the resume


@pytest.mark.usefixtures("one_thread")
@pytest.mark.parametrize("defense", ["none", "vq"])
def test_two_resumes_from_one_checkpoint_continue_bit_identically(tmp_path: Path, defense: str) -> None:
    """README: resume restores weights, optimizer, normalizer, codebook, replay and the RNG streams (mid-episode
    on InvertedPendulum, so both continue from the same fresh episode)."""
    first = start(tiny(defense, steps=200, checkpoint_every=200, codebook_size=512), tmp_path / "a", progress=False)
    first.train()
    shutil.copytree(tmp_path / "a", tmp_path / "b")
    runs = []
    for name in ("a", "b"):  # one after the other: a resume sets torch's global stream
        trainer = resume(tmp_path / name, steps=400, progress=False)
        assert trainer.step == 200 and trainer.replay.size == 200
        trainer.train()
        runs.append(trainer)
        assert trainer.step == 400 and RunDir(trainer.run.path).config().steps == 400
    states = [load_torch(RunDir(t.run.path).latest() / "agent.pt") for t in runs]
    same_state(states[0], states[1])
    assert np.array_equal(runs[0].replay.obs[:400], runs[1].replay.obs[:400])
    assert np.array_equal(runs[0].replay.obs[:200], first.replay.obs[:200])


def test_pa_atla_adversary_resumes_its_random_start_stream() -> None:
    """The director's PGD random starts continue after a resume where they left off, not from their seed."""
    torch.manual_seed(0)
    agent = SAC(4, 1, Identity()).requires_grad_(False)
    normalizer = Normalizer(4)
    normalizer.freeze()
    director = Director(4, 1, DirectorConfig()).state_dict()
    adversaries = [atla.PAATLA(0.3, start=1, every=100, steps=64, seed=3) for _ in range(2)]
    adversaries[0].load_state_dict({"refreshes": 1, "director": director}, 4, 1)
    obs = np.random.default_rng(0).normal(size=(6, 4)).astype(np.float32)
    for o in obs[:3]:
        adversaries[0].observe(agent, normalizer, o)
    adversaries[1].load_state_dict(copy.deepcopy(adversaries[0].state_dict()), 4, 1)
    seen = [[a.observe(agent, normalizer, o) for o in obs[3:]] for a in adversaries]
    assert all(np.array_equal(x, y) for x, y in zip(*seen))
    assert not np.array_equal(seen[0][0], obs[3])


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
