"""--device: where training runs (tirl.device). The CUDA tests run where torch sees a GPU and skip elsewhere."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch

from tirl import api
from tirl.attacks import PAPER_ATTACKS
from tirl.certificates import certify_run
from tirl.cli import main
from tirl.device import resolve_device
from tirl.errors import UsageError
from tirl.experiments.grid import expand
from tirl.run import TrainConfig, load_agent
from tirl.seeds import SeedEnsemble
from tirl.train import EVAL_SEED, check_device, resume, start

CUDA = torch.cuda.is_available()
needs_cuda = pytest.mark.skipif(not CUDA, reason="needs a CUDA device")
TINY = TrainConfig(env_id="InvertedPendulum-v5", steps=700, warmup_steps=500, eval_every=700, eval_episodes=2,
                   checkpoint_every=600)


def test_auto_is_cuda_only_where_torch_sees_one_and_cuda_without_one_is_refused(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert resolve_device("auto") == resolve_device("cpu") == torch.device("cpu")
    with pytest.raises(UsageError, match="--device cuda: torch sees no CUDA device"):
        resolve_device("cuda")
    with pytest.raises(UsageError, match="unknown --device 'gpu'; valid: auto, cpu, cuda"):
        resolve_device("gpu")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    assert resolve_device("auto") == resolve_device("cuda") == torch.device("cuda")


@pytest.mark.skipif(CUDA, reason="checks the refusal on a machine without CUDA")
def test_train_on_cuda_without_one_is_one_line_exit_2_and_writes_nothing(tmp_path, capsys):
    assert main(["train", "--device", "cuda", "--steps", "10", "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--device cuda" in err and "auto, cpu" in err
    assert not (tmp_path / "run").exists()


def test_pa_atla_is_refused_off_the_cpu_before_anything_is_written(tmp_path):
    config = dataclasses.replace(TINY, atla_steps=64).resolved()
    check_device(config, torch.device("cpu"))
    with pytest.raises(UsageError, match="--pa-atla trains on the CPU only.*use --device cpu"):
        start(config, tmp_path / "run", progress=False, device=torch.device("cuda"))
    assert not (tmp_path / "run").exists()


def test_a_grid_device_is_checked_and_leaves_every_hash_unchanged(tmp_path):
    text = "envs: [InvertedPendulum-v5]\ndefenses: {none: {}, bdr: {}}\nseeds: [0, 1]\ntrain: {steps: 100}\n"
    plans = {}
    for device in ("", "device: cpu\n", "device: cuda\n"):
        grid = tmp_path / "g.yaml"
        grid.write_text(text + device)
        plans[device] = expand(grid, tmp_path)
    assert len({tuple(j.hash for j in p.jobs) for p in plans.values()}) == 1
    assert [{j.device for j in p.train} for p in plans.values()] == [{"auto"}, {"cpu"}, {"cuda"}]
    grid.write_text(text + "device: gpu\n")
    with pytest.raises(UsageError, match="unknown device 'gpu'; valid: auto, cpu, cuda"):
        expand(grid, tmp_path)


@needs_cuda
@pytest.mark.parametrize("defense", [{"defense": "none", "sa_reg": 0.5}, {"defense": "bdr"},
                                     {"defense": "vq", "codebook_size": 64}])
def test_a_run_trains_on_cuda_then_resumes_and_evaluates_on_the_cpu(tmp_path, defense):
    config = dataclasses.replace(TINY, **defense)
    trainer = start(config, tmp_path / "run", progress=False, device=torch.device("cuda"))
    assert next(trainer.agent.parameters()).is_cuda
    summary = trainer.train()
    assert summary["steps"] == 700 and np.isfinite(summary["best_eval"])
    cpu = resume(tmp_path / "run", steps=800, progress=False, device=torch.device("cpu"))
    assert cpu.step == 700 and not next(cpu.agent.parameters()).is_cuda
    cpu.train()
    agent, _, _ = load_agent(tmp_path / "run")
    assert all(torch.isfinite(p).all() for p in agent.parameters())


@needs_cuda
def test_a_mixed_ensemble_with_a_large_vq_trains_on_cuda(tmp_path):
    """SAC, SA and a VQ big enough for the CPU index (searched by brute force on the GPU) as one ensemble."""
    configs = [TINY, dataclasses.replace(TINY, sa_reg=0.5), dataclasses.replace(TINY, defense="vq",
                                                                                codebook_size=60_000)]
    trainers = [start(c, tmp_path / f"m{i}", progress=False, device=torch.device("cuda"))
                for i, c in enumerate(configs)]
    summaries = SeedEnsemble(trainers).train()
    assert [s["steps"] for s in summaries] == [700] * 3
    assert trainers[2].agent.transform.codebook.is_cuda


@needs_cuda
def test_the_same_weights_act_and_judge_alike_on_cuda_and_the_cpu(tmp_path):
    trainer = start(dataclasses.replace(TINY, defense="vq", codebook_size=64), tmp_path / "run", progress=False)
    for _ in range(600):
        trainer.interact(trainer.explore(trainer.seen))
    trainer.update()
    s, a = trainer.sample()[:2]
    cpu = trainer.agent
    gpu = start(dataclasses.replace(TINY, defense="vq", codebook_size=64), tmp_path / "gpu", progress=False,
                device=torch.device("cuda")).agent
    gpu.load_state_dict(cpu.state_dict())
    torch.testing.assert_close(gpu.act(s.cuda(), deterministic=True).cpu(), cpu.act(s, deterministic=True),
                               atol=1e-5, rtol=1e-4)
    torch.testing.assert_close(gpu.critic(s.cuda(), a.cuda()).cpu(), cpu.critic(s, a), atol=1e-4, rtol=1e-4)


AGENTS = Path(__file__).resolve().parents[1] / "agents" / "InvertedPendulum-v5"


@needs_cuda
@pytest.mark.parametrize("agent, attacks", [("sac", list(PAPER_ATTACKS)), ("bdr", ["bin-flip", "worst-of"]),
                                            ("vq", ["codeword", "random-search", "worst-of-lookahead"])])
def test_a_shipped_agent_is_attacked_on_cuda_by_every_attack(agent, attacks):
    """Learned attackers train on the GPU too (a small budget); every arm's states pass the eps check."""
    loaded = api.load(AGENTS / agent, device="cuda")
    assert next(loaded.sac.parameters()).is_cuda
    results = api.evaluate(loaded, attacks=attacks, episodes=2, budget=0.02, max_steps=200, cache=False)
    arms = results.evaluations[0].arms
    assert [arm.attack for arm in arms] == attacks and all(np.isfinite(arm.returns).all() for arm in arms)


@needs_cuda
def test_certificates_on_cuda_match_the_cpu():
    cpu = certify_run(AGENTS / "vq", 0.3, 2, EVAL_SEED, 200)
    gpu = certify_run(AGENTS / "vq", 0.3, 2, EVAL_SEED, 200, torch.device("cuda"))
    assert gpu["steps"] == cpu["steps"]
    assert abs(gpu["radius"]["mean"] - cpu["radius"]["mean"]) < 1e-3 * max(cpu["radius"]["mean"], 1.0)
