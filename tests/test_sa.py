"""The SA regularizer (SAC-SA, TIRL + SA): value, effect, ramp, config, CLI and a training smoke run."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest
import torch

from conftest import PENDULUM
from tirl.agent.networks import Actor
from tirl.agent.sa import SARegularizer, actor_regularizer, perturbed_states
from tirl.agent.sac import SAC, SACConfig
from tirl.attacks.pgd import gaussian_kl
from tirl.cli import main
from tirl.run import method_name
from tirl.run import RunDir, TrainConfig
from tirl.train import resume
from tirl.transforms import BDR, Identity
from tirl.transforms.members import MemberTransforms


def small_actor(seed: int = 0) -> Actor:
    torch.manual_seed(seed)
    return Actor(1, 4, 2, (32, 32))


@pytest.mark.parametrize("transform", [Identity(), BDR(0.05)], ids=["none", "bdr"])
def test_regularizer_zero_at_eps_zero_positive_otherwise(transform) -> None:
    actor, s = small_actor(), torch.randn(1, 64, 4)
    reg = SARegularizer(kappa=1.0, eps=0.3, start=10, ramp=0)
    assert actor_regularizer([reg], actor, transform, 9)(s).item() == 0.0  # radius 0 before the ramp
    loss = actor_regularizer([reg], actor, transform, 10)(s)
    assert loss.item() > 0 and loss.requires_grad
    off = SARegularizer(kappa=0.0, eps=0.3, start=0, ramp=0)
    assert actor_regularizer([off], actor, transform, 10)(s).item() == 0.0
    assert actor_regularizer([None], actor, transform, 10) is None


def test_perturbed_states_stay_in_ball_and_raise_the_kl() -> None:
    actor, s = small_actor(), torch.randn(1, 64, 4)
    torch.manual_seed(1)
    s_adv = perturbed_states(actor, s, [0.3], steps=5)
    assert (s_adv - s).abs().max() <= 0.3 + 1e-6
    with torch.no_grad():
        clean = actor(s)
        found = gaussian_kl(*clean, *actor(s_adv)).mean()
        uniform = gaussian_kl(*clean, *actor(s + (torch.rand_like(s) * 2 - 1) * 0.3)).mean()
    assert found > uniform


def perturbed_kl(agent: SAC, s: torch.Tensor, eps: float) -> float:
    torch.manual_seed(7)
    s_adv = perturbed_states(lambda x: agent.actor(agent.transform(x)), s, [eps], steps=10)
    with torch.no_grad():
        return float(gaussian_kl(*agent.actor(s), *agent.actor(s_adv)).mean())


def test_regularizer_makes_the_policy_smoother_than_kappa_zero() -> None:
    """The same SAC updates on a fixed batch, with and without the regularizer: the KL to s~ shrinks."""
    torch.manual_seed(0)
    batch = [torch.randn(1, 64, 4), torch.rand(1, 64, 1) * 2 - 1, torch.randn(1, 64) * 3, torch.randn(1, 64, 4),
             torch.zeros(1, 64)]
    kls = {}
    for kappa in (0.0, 5.0):
        torch.manual_seed(1)
        agent = SAC(4, 1, Identity(), SACConfig(hidden=(32, 32), lr=3e-3))
        reg = SARegularizer(kappa=kappa, eps=1.0, start=0, ramp=0)
        for step in range(60):
            agent.update(*batch, actor_regularizer([reg], agent.actor, agent.transform, step))
        kls[kappa] = perturbed_kl(agent, batch[0], 1.0)
    assert kls[5.0] < 0.25 * kls[0.0], kls  # measured: about 30x smaller


def test_ensemble_members_have_their_own_sa_terms() -> None:
    """Members [SA kappa 1 eps 0.3, no SA, SA kappa 2 eps 0.1 on BDR]: the SA members' terms are exactly those
    of the two-member ensemble of them, the member without SA gets exactly 0 and no gradient from it."""
    torch.manual_seed(0)
    three = Actor(3, 4, 2, (32, 32))
    pair = Actor(2, 4, 2, (32, 32))
    pair.load_state_dict({k: v[[0, 2]] for k, v in three.state_dict().items()})
    regs = [SARegularizer(1.0, 0.3, 0, 0), None, SARegularizer(2.0, 0.1, 0, 0)]
    transforms = [Identity(), Identity(), BDR(0.05)]
    s = torch.randn(3, 64, 4)
    torch.manual_seed(1)
    loss = actor_regularizer(regs, three, MemberTransforms(transforms), 5)(s)
    torch.manual_seed(1)
    both = MemberTransforms([transforms[0], transforms[2]])
    expected = actor_regularizer([regs[0], regs[2]], pair, both, 5)(s[[0, 2]])
    assert loss[1].item() == 0.0 and torch.equal(loss[[0, 2]], expected) and (expected > 0).all()
    loss.sum().backward()
    assert all(p.grad[1].abs().max() == 0 and p.grad[0].abs().max() > 0 for p in three.parameters())


def test_ramp_schedule() -> None:
    reg = SARegularizer(kappa=1.0, eps=0.3, start=100, ramp=200)
    assert [reg.eps_at(t) for t in (0, 99, 100, 200, 300, 10_000)] == pytest.approx([0, 0, 0, 0.15, 0.3, 0.3])
    at_once = SARegularizer(kappa=1.0, eps=0.3, start=100, ramp=0)
    assert (at_once.eps_at(99), at_once.eps_at(100)) == (0.0, 0.3)


def test_config_defaults_and_round_trip() -> None:
    sa = TrainConfig(env_id=PENDULUM, sa_reg=0.5, steps=1_000, warmup_steps=200).resolved()
    assert (sa.sa_eps, sa.sa_ramp, sa.sa_steps) == (0.3, 200, 5)  # preset eps; a quarter of 800 steps
    assert TrainConfig.from_json(json.loads(json.dumps(sa.to_json()))) == sa
    plain = TrainConfig(env_id=PENDULUM).resolved()
    assert (plain.sa_reg, plain.sa_eps, plain.sa_ramp) == (0.0, None, None)


def test_old_config_without_sa_fields_still_loads() -> None:
    old = TrainConfig(env_id=PENDULUM).resolved().to_json()
    for key in ("sa_reg", "sa_eps", "sa_steps", "sa_ramp", "origin"):
        del old[key]
    config = TrainConfig.from_json(old)
    assert config.sa_reg == 0.0 and config.origin == "tirl"
    assert method_name(config, None) == "SAC"


def test_method_names() -> None:
    sa = TrainConfig(env_id=PENDULUM, sa_reg=0.5)
    assert method_name(sa, None) == "SAC-SA"
    assert method_name(dataclasses.replace(sa, defense="vq"), None) == "SAC-TIRL-VQ+SA"


@pytest.mark.parametrize("flags", [["--sa-reg", "-1"], ["--sa-reg", "nan"], ["--sa-reg", "0.5", "--sa-eps", "-0.1"],
                                   ["--sa-reg", "0.5", "--sa-steps", "0"], ["--sa-reg", "0.5", "--sa-ramp", "-5"]])
def test_cli_rejects_bad_sa_settings(tmp_path: Path, capsys, flags: list[str]) -> None:
    assert main(["train", "--env", PENDULUM, *flags, "--out", str(tmp_path / "run"), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("tirl: error: --sa-") and err.count("\n") == 1
    assert not (tmp_path / "run").exists()


def test_tirl_vq_sa_trains_and_resumes(tmp_path: Path, capsys) -> None:
    run = tmp_path / "run"
    common = ["--threads", "1", "--no-progress"]
    assert main(["train", "--env", PENDULUM, "--defense", "vq", "--codebook-size", "32", "--sa-reg", "0.5",
                 "--steps", "150", "--warmup", "100", "--sa-ramp", "20", "--eval-every", "100000",
                 "--checkpoint-every", "50", "--out", str(run), *common]) == 0
    config = RunDir(run).config()
    assert (config.sa_reg, config.sa_eps, config.sa_ramp) == (0.5, 0.3, 20)
    assert main(["train", "--resume", str(run), "--steps", "200", *common]) == 0
    assert json.loads(capsys.readouterr().out.splitlines()[-1])["steps"] == 200
    trainer = resume(run, progress=False)  # past the ramp: the update carries a positive SA term
    assert trainer.step == 200 and float(trainer.update()["loss/actor_reg"]) > 0
