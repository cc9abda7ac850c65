"""`tirl export`: evaluation-only copies of runs (the shipped demo agents) and `tirl demo`'s bad input."""

from __future__ import annotations

import dataclasses
import shutil
from pathlib import Path

import pytest
import torch
from conftest import untrained_run

from tirl.checkpoint import load_torch, read_json, save_torch
from tirl.cli import main
from tirl.commands.demo import evaluate_jobs
from tirl.denoiser import DenoiserConfig, train_denoiser
from tirl.attacks import LEARNED_ATTACKS
from tirl.evaluation import EvalSettings, attacker_files, evaluate
from tirl.export import export_run, learned_attackers, train_command
from tirl.run import RunDir, TrainConfig

pytestmark = pytest.mark.usefixtures("one_thread")

QUICK = EvalSettings(attacks=("random", "min-q"), eps=0.3, threats=("gray", "white"), episodes=2, max_steps=50,
                     options={"steps": 3})


def returns(run: Path) -> list[list[float]]:
    [ev] = evaluate([run], QUICK)
    return [arm.returns for arm in (ev.natural, *ev.arms)]


def test_export_keeps_what_evaluation_needs_and_gives_the_same_numbers(trained_pendulum, tmp_path: Path) -> None:
    src = shutil.copytree(trained_pendulum("bdr"), tmp_path / "src", ignore=shutil.ignore_patterns("evals", "tb"))
    (src / "attackers").mkdir(exist_ok=True)
    policy, value = torch.ones(2), torch.zeros(3)
    save_torch(src / "attackers" / "pa-ad-0123.pt", {"director": {"policy.action_net.weight": policy,
                                                                 "policy.value_net.weight": value}})
    (src / "attackers" / "robust-sarsa-choice-0123.pt").write_bytes(b"chosen critic")
    (src / "attackers" / "robust-sarsa-critics-0123.pt").write_bytes(b"training-only ensemble")
    dest = export_run(src, tmp_path / "shipped")
    state = load_torch(RunDir(dest).latest() / "agent.pt")
    assert set(state) == {"model", "normalizer", "progress"} and not any("critic_target" in k for k in state["model"])
    assert not list(dest.rglob("replay.npz")) and not (dest / "tb").exists()
    director = load_torch(dest / "attackers" / "pa-ad-0123.pt")["director"]  # attacking reads no value function
    assert list(director) == ["policy.action_net.weight"] and torch.equal(director["policy.action_net.weight"], policy)
    assert (dest / "attackers" / "robust-sarsa-choice-0123.pt").read_bytes() == b"chosen critic"
    assert not (dest / "attackers" / "robust-sarsa-critics-0123.pt").exists()
    assert read_json(dest / "provenance.json")["train_command"].startswith("tirl train --env InvertedPendulum-v5")
    size = sum(f.stat().st_size for f in dest.rglob("*") if f.is_file())
    assert size < sum(f.stat().st_size for f in src.rglob("*") if f.is_file()) / 2
    assert returns(dest) == returns(src)


def test_export_with_an_attack_budget_keeps_the_attackers_that_evaluation_at_it_loads(trained_pendulum,
                                                                                       tmp_path: Path) -> None:
    """With --attack-budget, an export carries the RS choice and PA-AD director files of that budget (for the run
    and each of its denoisers, gray- and white-box) and drops those of other budgets."""
    src = shutil.copytree(trained_pendulum("none"), tmp_path / "src", ignore=shutil.ignore_patterns("evals", "tb"))
    quarter, full = learned_attackers(src, 0.25, []), learned_attackers(src, 1.0, [])
    assert len(quarter) == len(full) == 4 and not quarter & full  # RS and PA-AD x gray, white; keys by budget
    settings = EvalSettings(attacks=LEARNED_ATTACKS, threats=("white",), budget=0.25)
    assert {p.name for p in attacker_files(src, settings)} < quarter
    (src / "attackers").mkdir(exist_ok=True)
    for name in quarter | full:
        save_torch(src / "attackers" / name, {"director": {"policy.action_net.weight": torch.ones(1)}, "name": name})
    dest = export_run(src, tmp_path / "shipped", attack_budget=0.25)
    assert {p.name for p in (dest / "attackers").iterdir()} == quarter
    assert main(["export", str(src), str(tmp_path / "zero"), "--attack-budget", "0"]) == 2
    assert not (tmp_path / "zero").exists()


def test_export_ships_a_chosen_denoiser_fit_under_its_kinds_name(trained_pendulum, tmp_path: Path, capsys) -> None:
    """--denoiser 'aed[clean_fraction=0.5]' ships that fit as the export's aed: `--defense aed` on the export is
    the same victim (so the same cached attackers) as the variant on the source; the default fit stays behind."""
    src = shutil.copytree(trained_pendulum("none"), tmp_path / "src", ignore=shutil.ignore_patterns("evals", "tb"))
    fast = dict(kind="ae", max_states=600, holdout=0, epochs=1, batch_size=64)
    train_denoiser(src, DenoiserConfig(**fast), progress=False)
    variant = train_denoiser(src, DenoiserConfig(**fast, clean_fraction=0.5, seed=1), progress=False,
                             out=src / "denoisers" / "ae[clean_fraction=0.5].pt").path
    dest = export_run(src, tmp_path / "shipped", denoisers=["aed[clean_fraction=0.5]"])
    assert sorted(p.name for p in (dest / "denoisers").iterdir()) == ["ae.json", "ae.pt"]
    assert (dest / "denoisers" / "ae.pt").read_bytes() == variant.read_bytes()
    assert learned_attackers(dest, 1.0, ["aed"]) == learned_attackers(src, 1.0, ["aed[clean_fraction=0.5]"])
    assert learned_attackers(dest, 1.0, ["aed"]) != learned_attackers(src, 1.0, ["aed"])
    for bad, message in ((["vaed"], "no denoiser 'vaed'"), (["aed", "aed[clean_fraction=0.5]"], "two aed")):
        assert main(["export", str(src), str(tmp_path / "bad"), *(f"--denoiser={d}" for d in bad)]) == 2
        assert message in capsys.readouterr().err and not (tmp_path / "bad").exists()


def test_train_command_reproduces_the_config() -> None:
    config = TrainConfig(env_id="Hopper-v5", defense="vq", codebook_size=1000, steps=5000, seed=3,
                         norm_freeze="never").resolved()
    command = train_command(config)
    assert "--codebook-size 1000" in command and "--seed 3" in command and "--norm-freeze never" in command
    assert "--bin-width" not in command
    bdr = train_command(dataclasses.replace(config, defense="bdr"))
    assert "--bin-width 0.15" in bdr and "--codebook-size" not in bdr
    assert "--sa-reg" not in command and "--pa-atla" not in command and "--precision fp32" in command
    sa = train_command(dataclasses.replace(config, sa_reg=0.5))  # SAC-SA's radius and ramp, resolved
    assert "--sa-reg 0.5 --sa-eps 0.075 --sa-steps 5 --sa-ramp 0" in sa


def test_export_refuses_a_non_empty_destination_and_a_non_run(trained_pendulum, tmp_path: Path, capsys) -> None:
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "keep.txt").write_text("mine")
    assert main(["export", str(trained_pendulum("none")), str(tmp_path / "full")]) == 2
    assert "not empty" in capsys.readouterr().err
    assert (tmp_path / "full" / "keep.txt").read_text() == "mine"
    assert main(["export", str(tmp_path), str(tmp_path / "other")]) == 2
    assert "not a tirl run directory" in capsys.readouterr().err


def test_demo_jobs_give_the_same_evaluations_in_two_processes_as_in_one(tmp_path: Path) -> None:
    """`tirl demo` spreads its jobs over processes; every arm's returns match the in-process ones, in job order."""
    runs = [untrained_run(tmp_path / name, defense, seed) for name, defense, seed in
            (("a", "bdr", 0), ("b", "none", 1), ("c", "vq", 2))]
    jobs = [(runs[:2], dataclasses.replace(QUICK, threats=("white",))), (runs[2:], QUICK)]

    def arms(results: list) -> list:
        return [(ev.run, [(a.attack, a.threat, a.returns) for a in (ev.natural, *ev.arms)]) for job in results
                for ev in job]

    assert arms(evaluate_jobs(jobs, 2)) == arms(evaluate_jobs(jobs, 1))


@pytest.mark.parametrize("args, message", [
    (["--envs", "Ant-v5"], "no shipped agents for Ant-v5"),
    (["--agents", "nowhere", "--envs", "Hopper-v5"], "no shipped agent at nowhere"),
    (["--workers", "0"], "--workers must be >= 1, got 0"),
])
def test_demo_bad_input_exits_2_with_one_line(tmp_path: Path, capsys, args: list[str], message: str) -> None:
    assert main(["demo", "--out", str(tmp_path / "demo"), *args]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1
