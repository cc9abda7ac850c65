"""Seeds trained as one batched ensemble: bitwise the plain trainer at E = 1, each seed its own run at E > 1."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from conftest import PENDULUM
from tirl import train as training
from tirl.agent.sac import SACConfig
from tirl.cli import main
from tirl.run import RunDir, TrainConfig, load_agent
from tirl.seeds import (SeedEnsemble, ensemble_key, member_slice, networks, parse_seeds, resume_seeds,
                        start_ensemble, start_seeds)
from tirl.errors import UsageError
from tirl.transforms import BDR, VQ, Identity

SMALL = TrainConfig(env_id=PENDULUM, steps=400, warmup_steps=200, eval_every=300, eval_episodes=1,
                    checkpoint_every=200, replay_size=1000, sac=SACConfig(hidden=(32, 32), batch_size=32))
COMMON = ["--threads", "1", "--no-progress"]


def same(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


VQ_SMALL = dataclasses.replace(SMALL, defense="vq", codebook_size=32)


@pytest.mark.parametrize("config", [SMALL, dataclasses.replace(SMALL, defense="bdr", bin_width=0.1, sa_reg=0.5),
                                    VQ_SMALL, dataclasses.replace(VQ_SMALL, vq_mode="official")],
                         ids=["sac", "bdr+sa", "vq", "vq-official"])
def test_one_seed_ensemble_is_bitwise_the_plain_trainer(tmp_path: Path, config: TrainConfig) -> None:
    torch.set_num_threads(1)
    plain = training.start(dataclasses.replace(config, seed=4), tmp_path / "plain", progress=False)
    plain.train()
    ensemble = start_seeds(config, [4], [tmp_path / "ens"], progress=False)
    ensemble.train()
    member = ensemble.members[0]
    assert same(member.agent.state_dict(), plain.agent.state_dict())
    assert member.episodes == plain.episodes and member.best_eval == plain.best_eval
    assert np.array_equal(member.replay.obs, plain.replay.obs)


@pytest.mark.parametrize("config", [SMALL, dataclasses.replace(SMALL, defense="vq", codebook_size=50_000)],
                         ids=["sac", "vq-index"])
def test_each_seed_starts_as_its_separate_run_and_warms_up_identically(tmp_path: Path, config: TrainConfig) -> None:
    config = dataclasses.replace(config, steps=200)  # warm-up (uniform actions), then one update at step 200
    seeds = [1, 2, 3]
    ensemble = start_seeds(config, seeds, [tmp_path / f"s{s}" for s in seeds], progress=False)
    initial = {k: v.clone() for k, v in networks(ensemble.agent).items()}
    ensemble.train()
    for i, seed in enumerate(seeds):
        alone = training.start(dataclasses.replace(config, seed=seed), tmp_path / f"alone{seed}", progress=False)
        assert same(member_slice(initial, i, len(seeds)), networks(alone.agent))
        alone.train()
        assert np.array_equal(ensemble.members[i].replay.act, alone.replay.act)  # the seed's own numpy stream
        assert np.array_equal(ensemble.members[i].replay.obs, alone.replay.obs)  # and its own environment
        # its own transformation: a VQ codebook initialised from its replay, then a k-means step on its batch
        assert same(ensemble.members[i].agent.transform.state_dict(), alone.agent.transform.state_dict())
    assert not np.array_equal(ensemble.members[0].replay.act, ensemble.members[1].replay.act)
    if config.defense == "vq":
        codebooks = [m.agent.transform.codebook for m in ensemble.members]
        assert not torch.equal(codebooks[0], codebooks[1]) and ensemble.members[0].agent.transform._index is not None


@pytest.mark.parametrize("defense", [["bdr", "--bin-width", "0.1"], ["vq", "--codebook-size", "32"]],
                         ids=["bdr", "vq"])
def test_cli_seeds_train_resume_together_and_alone(tmp_path: Path, capsys, defense: list[str]) -> None:
    base = ["train", "--env", PENDULUM, "--defense", *defense, "--warmup", "200",
            "--eval-every", "300", "--checkpoint-every", "200", *COMMON]
    assert main([*base, "--seeds", "1-3", "--steps", "400", "--out", str(tmp_path)]) == 0
    runs = [tmp_path / f"{PENDULUM}-{defense[0]}-s{s}" for s in (1, 2, 3)]
    lines = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert [line["run"] for line in lines] == [str(r) for r in runs] and all(line["steps"] == 400 for line in lines)
    agents = [load_agent(r)[0].actor.state_dict() for r in runs]
    assert not same(agents[0], agents[1]) and [RunDir(r).config().seed for r in runs] == [1, 2, 3]
    codebooks = [load_agent(r)[0].transform.state_dict().get("codebook") for r in runs]
    assert defense[0] == "bdr" or not torch.equal(codebooks[0], codebooks[1])  # one codebook per member
    assert main(["train", "--resume", *map(str, runs), "--steps", "500", *COMMON]) == 0
    assert [json.loads(line)["steps"] for line in capsys.readouterr().out.splitlines()] == [500] * 3
    assert main(["train", "--resume", str(runs[1]), "--steps", "600", *COMMON]) == 0  # a member is a normal run
    assert json.loads(capsys.readouterr().out)["steps"] == 600
    assert main(["train", "--resume", *map(str, runs), "--steps", "700", *COMMON]) == 2
    assert "different steps" in capsys.readouterr().err


@pytest.mark.parametrize("config", [SMALL, dataclasses.replace(VQ_SMALL, vq_mode="official")],
                         ids=["sac", "vq-official"])
def test_members_write_back_their_own_optimizer_state(tmp_path: Path, config: TrainConfig) -> None:
    config = dataclasses.replace(config, steps=260)  # official VQ: each codebook is a parameter of the one Adam
    ensemble = start_seeds(config, [5, 6], [tmp_path / "a", tmp_path / "b"], progress=False)
    ensemble.train()
    again = resume_seeds([tmp_path / "a", tmp_path / "b"], progress=False)
    assert same(again.agent.state_dict(), ensemble.agent.state_dict())
    saved, loaded = ensemble.agent.optimizer.state_dict()["state"], again.agent.optimizer.state_dict()["state"]
    assert all(same(saved[k], loaded[k]) for k in saved)
    assert isinstance(again, SeedEnsemble)


BDR_SMALL = dataclasses.replace(SMALL, defense="bdr", bin_width=0.1)


def test_a_member_is_bitwise_independent_of_its_partners_defenses(tmp_path: Path) -> None:
    """SAC seed 1 beside SAC, BDR or VQ seed 2 (the same draws from the shared generator): the same run."""
    runs = []
    for name, partner in [("sac", SMALL), ("bdr", BDR_SMALL), ("vq", VQ_SMALL)]:
        configs = [dataclasses.replace(SMALL, seed=1), dataclasses.replace(partner, seed=2)]
        ensemble = start_ensemble(configs, [tmp_path / name / "a", tmp_path / name / "b"], progress=False)
        ensemble.train()
        runs.append(ensemble.members)
    for (a, partner), (b, other) in zip(runs, runs[1:]):
        assert same(a.agent.state_dict(), b.agent.state_dict()) and a.best_eval == b.best_eval
        assert np.array_equal(a.replay.obs, b.replay.obs) and a.episodes == b.episodes
        assert not np.array_equal(partner.replay.obs, other.replay.obs)  # the partners did differ
    assert [type(m.agent.transform) for _, m in runs] == [Identity, BDR, VQ]


def test_mixed_ensemble_trains_and_resumes_together_and_alone(tmp_path: Path, capsys) -> None:
    """SAC, BDR, VQ and SAC-SA (and VQ + SA at another kappa) as one ensemble; each run its own method."""
    configs = [SMALL, BDR_SMALL, VQ_SMALL, dataclasses.replace(SMALL, sa_reg=0.5, sa_ramp=50),
               dataclasses.replace(VQ_SMALL, codebook_size=16, sa_reg=2.0, sa_eps=0.1)]
    runs = [tmp_path / f"m{i}" for i in range(len(configs))]
    ensemble = start_ensemble(configs, runs, progress=False)
    ensemble.train()
    assert [("loss/actor_reg" in m.metrics, "vq/perplexity" in m.metrics) for m in ensemble.members] == [
        (False, False), (False, False), (False, True), (True, False), (True, True)]
    assert float(ensemble.members[3].metrics["loss/actor_reg"]) > 0
    agents = [load_agent(r)[0] for r in runs]
    assert [a.transform.K for a in agents if isinstance(a.transform, VQ)] == [32, 16]
    assert main(["train", "--resume", *map(str, runs), "--steps", "500", *COMMON]) == 0
    assert [json.loads(line)["steps"] for line in capsys.readouterr().out.splitlines()] == [500] * 5
    assert main(["train", "--resume", str(runs[4]), "--steps", "600", *COMMON]) == 0
    assert json.loads(capsys.readouterr().out)["steps"] == 600
    assert [RunDir(r).config().defense for r in runs] == ["none", "bdr", "vq", "none", "vq"]


@pytest.mark.parametrize("other, message", [
    (dataclasses.replace(SMALL, steps=500), "these differ: steps"),
    (dataclasses.replace(SMALL, sac=SACConfig(hidden=(64, 64), batch_size=32)), "these differ: sac"),
    (dataclasses.replace(SMALL, atla_steps=100), "--pa-atla"),
    (dataclasses.replace(SMALL, sa_reg=0.5, sa_steps=3), "--sa-steps"),
])
def test_ensembles_refuse_members_that_cannot_share_networks(tmp_path: Path, other: TrainConfig,
                                                             message: str) -> None:
    with pytest.raises(UsageError, match=message):
        start_ensemble([dataclasses.replace(SMALL, sa_reg=0.5), other], [tmp_path / "a", tmp_path / "b"])
    assert not (tmp_path / "a").exists()


def test_ensemble_key_groups_exactly_the_runs_that_can_train_together() -> None:
    together = [SMALL, BDR_SMALL, VQ_SMALL, dataclasses.replace(VQ_SMALL, codebook_size=64, seed=3, sa_reg=0.5)]
    assert all(ensemble_key(c) == ensemble_key(SMALL) for c in together)
    apart = [dataclasses.replace(SMALL, steps=500), dataclasses.replace(SMALL, sa_reg=0.5, sa_steps=3),
             dataclasses.replace(SMALL, env_id="Hopper-v5")]
    assert all(ensemble_key(c) != ensemble_key(SMALL) for c in apart)
    assert ensemble_key(dataclasses.replace(SMALL, atla_steps=100)) is None


@pytest.mark.parametrize("text", ["", "a-b", "3,3", "-1", "5-2"])
def test_bad_seed_lists_are_rejected(text: str) -> None:
    with pytest.raises(UsageError, match="--seeds"):
        parse_seeds(text)


def test_parse_seeds() -> None:
    assert parse_seeds("1-3,9") == [1, 2, 3, 9] and parse_seeds("4") == [4]


@pytest.mark.parametrize("flags, message", [
    (["--seeds", "1-2", "--pa-atla"], "--seeds does not support --pa-atla"),
    (["--seeds", "x"], "--seeds must look like 1-5"),
    (["--seeds", "1-2", "--precision", "fp16"], "unknown --precision 'fp16'; valid: auto, fp32, bf16"),
])
def test_cli_rejects_unsupported_ensembles_before_writing(tmp_path: Path, capsys, flags, message) -> None:
    assert main(["train", "--env", PENDULUM, *flags, "--out", str(tmp_path / "out"), *COMMON]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"tirl: error: {message}") and err.count("\n") == 1
    assert not (tmp_path / "out").exists()
