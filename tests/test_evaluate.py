"""The batched, paired evaluator, its aggregation, the paper-style table and `tirl evaluate`'s bad inputs."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from tirl.attacks import ATTACKS, Attack, AttackContext, Victim
from tirl.cli import main
from tirl.envs import make_env
from tirl.evaluation import (ArmResult, EvalSettings, RunEvaluation, aggregate, episode_seeds, evaluate, group_key,
                           run_arm, summary_json)
from tirl.run import RunDir, TrainConfig, load_agent
from tirl.table import markdown_table, near_best, summary_tables

from conftest import copy_run, untrained_run

PENDULUM = "InvertedPendulum-v5"


pytestmark = pytest.mark.usefixtures("one_thread")


def numbers(evaluation: RunEvaluation) -> list[dict]:
    """Every arm's results without its wall time."""
    return [{k: v for k, v in dataclasses.asdict(arm).items() if k != "wall_s"}
            for arm in (evaluation.natural, *evaluation.arms)]


QUICK = EvalSettings(attacks=("random", "action-diff", "min-q"), eps=0.2, threats=("gray", "white"), episodes=3,
                     max_steps=25, options={"steps": 5})


def test_evaluation_is_deterministic_and_paired(tmp_path: Path) -> None:
    run = untrained_run(tmp_path / "run", defense="bdr")
    (first,), (second,) = evaluate([run], QUICK), evaluate([run], QUICK)
    assert numbers(first) == numbers(second)
    (other,) = evaluate([run], dataclasses.replace(QUICK, attacks=("min-q",), threats=("white",)))
    assert numbers(other)[0] == numbers(first)[0]  # the clean arm does not depend on the attacks run
    for arm in (first.natural, *first.arms):
        assert arm.seeds == episode_seeds(3) == [12345, 12346, 12347]
    assert first.natural.action_diff == 0 and first.natural.unchanged == 1
    assert any(arm.unchanged < 1 for arm in first.arms)
    assert len({(a.attack, a.threat) for a in first.arms}) == 6


class Recorder(Attack):
    """A learned-attack stand-in that perturbs nothing and records how the evaluator drives it."""

    name = "recorder"
    calls: list[tuple] = []

    def __init__(self, eps: float, seed: int | None = None):
        super().__init__(eps)
        self.seed = seed

    def prepare(self, victim: Victim, context: AttackContext) -> None:
        Recorder.calls.append(("prepare", victim.threat, context, self.seed))

    def reset(self, n_envs: int) -> None:
        Recorder.calls.append(("reset", n_envs))

    def perturb(self, victim: Victim, s: torch.Tensor) -> torch.Tensor:
        return s.clone()


def test_learned_attacks_are_prepared_and_reset_and_a_null_attack_matches_the_clean_arm(tmp_path: Path,
                                                                                        monkeypatch) -> None:
    monkeypatch.setitem(ATTACKS, "recorder", f"{Recorder.__module__}:Recorder")
    monkeypatch.setattr("tirl.evaluation.LEARNED_ATTACKS", ("recorder",))
    monkeypatch.setattr(Recorder, "calls", [])
    run = untrained_run(tmp_path / "run")
    settings = dataclasses.replace(QUICK, attacks=("recorder",), seed=7, budget=0.5)
    (result,) = evaluate([run], settings)
    prepares = [c for c in Recorder.calls if c[0] == "prepare"]
    assert [c[1] for c in prepares] == ["gray", "white"] and ("reset", 3) in Recorder.calls
    context = prepares[0][2]
    assert (context.env_id, context.cache_dir, context.seed, context.budget) == (PENDULUM, run / "attackers", 7, 0.5)
    assert context.normalizer.frozen and prepares[0][3] == 7
    for arm in result.arms:
        assert arm.returns == result.natural.returns and arm.unchanged == 1 and arm.action_diff == 0
        assert arm.column == "recorder@0.5"  # a learned attack below its full budget: its own column and file
    assert (run / "evals" / "recorder-white-eps0.2-budget0.5.json").exists()


def test_arms_are_written_as_json(tmp_path: Path) -> None:
    run = untrained_run(tmp_path / "run")
    evaluate([run], dataclasses.replace(QUICK, attacks=("min-q",), threats=("gray",), options={"restarts": 1}))
    saved = json.loads((run / "evals" / "min-q-gray-eps0.2-restarts1.json").read_text())
    natural = json.loads((run / "evals" / "natural.json").read_text())
    assert saved["attack"] == "min-q" and saved["options"] == {"restarts": 1} and len(saved["returns"]) == 3
    assert saved["mean"] == pytest.approx(np.mean(saved["returns"])) and natural["attack"] == "natural"
    assert saved["ms_per_step"] == pytest.approx(1e3 * saved["wall_s"] / sum(saved["lengths"]))  # its cost per step
    assert not list((run / "evals").glob(".*.tmp"))


def test_lockstep_batch_equals_one_episode_at_a_time(tmp_path: Path) -> None:
    agent, normalizer, config = load_agent(untrained_run(tmp_path / "run"))
    victim = Victim(agent.actor, agent.critic, agent.transform, "gray")
    seeds, envs = episode_seeds(5), [make_env(PENDULUM) for _ in range(5)]
    batched = run_arm(victim, None, envs, normalizer, seeds, max_steps=200)
    single = [run_arm(victim, None, envs[-1:], normalizer, [seed], max_steps=200) for seed in seeds]  # env reused
    assert batched.lengths == [r.lengths[0] for r in single]
    assert np.allclose(batched.returns, [r.returns[0] for r in single], rtol=1e-4)


def test_min_q_breaks_a_trained_pendulum_where_random_noise_of_the_same_size_does_not(trained_pendulum,
                                                                                      tmp_path: Path) -> None:
    """eps 0.5: the fixture agent, trained only until it balances, withstands PGD-10 at the paper's 0.3 on
    some episodes; at 0.5 Min Q takes it below half its clean return (about 100 of 1000) while uniform noise
    of the same size leaves it above half (about 680), so a perturbation of that size alone does not pass."""
    run = copy_run(trained_pendulum("none"), tmp_path / "ip")
    settings = EvalSettings(attacks=("random", "min-q"), eps=0.5, threats=("gray",), episodes=5)
    (result,) = evaluate([run], settings)
    random, min_q = result.arms
    assert result.natural.mean > 900
    assert min_q.mean < result.natural.mean / 2 and min_q.mean < random.mean
    assert random.mean > result.natural.mean / 2  # the bar above is not met by any perturbation of size eps
    assert min_q.action_diff > 0 and min_q.unchanged == 0  # no transformation: every perturbation counts


def arm(attack: str, mean: float, threat: str = "gray") -> ArmResult:
    return ArmResult(attack, threat if attack != "natural" else "none", 0.1, [0, 1], [mean - 1, mean + 1], [1, 1],
                     0.0, 0.0, 0.0)


def fake_run(name: str, defense: str, seed: int, natural: float, attacks: dict[str, float]) -> RunEvaluation:
    config = TrainConfig(env_id=PENDULUM, defense=defense, seed=seed).resolved()
    return RunEvaluation(name, PENDULUM, defense, group_key(config, None), arm("natural", natural),
                         [arm(a, m) for a, m in attacks.items()])


def test_aggregate_is_mean_and_population_std_of_per_run_means() -> None:
    runs = [fake_run("a0", "none", 0, 1000, {"random": 900, "min-q": 300}),
            fake_run("a1", "none", 1, 800, {"random": 700, "min-q": 500}),
            fake_run("b0", "bdr", 0, 1000, {"random": 1000, "min-q": 950})]
    none, bdr = aggregate(runs)
    assert none.runs == ["a0", "a1"] and bdr.runs == ["b0"]
    scores = none.scores
    assert scores["natural"] == (900, 100)  # np.std with ddof=0, as the paper
    assert scores["min-q"] == (400, 100)
    assert scores["worst"] == (400, 100)  # per run: min(900, 300) = 300 and min(700, 500) = 500
    assert scores["attack-average"] == (600, 0)
    assert scores["average"] == pytest.approx(((2200 / 3 + 2000 / 3) / 2, (2200 / 3 - 2000 / 3) / 2))
    assert bdr.scores["worst"][0] == 950 and math.isnan(bdr.scores["worst"][1])  # one run: no std
    assert (none.method, bdr.method) == ("none", "bdr")


def test_paired_worst_takes_each_episodes_lowest_return_and_beyond_the_paper_stays_out_of_average() -> None:
    def returns_arm(attack: str, returns: list[float], **options) -> ArmResult:
        return ArmResult(attack, "white", 0.1, [0, 1], returns, [1, 1], 0.0, 0.0, 0.0, options=options)

    run = fake_run("a0", "none", 0, 100, {})
    run.arms = [returns_arm("random", [100, 10]), returns_arm("pa-ad", [20, 80], budget=0.25),
                returns_arm("worst-of", [5, 90])]
    (summary,) = aggregate([run])
    scores = {k: v[0] for k, v in summary.scores.items()}
    assert scores["pa-ad@0.25"] == 50 and "pa-ad" not in scores
    assert scores["worst"] == 50 and scores["worst-paired"] == 15  # min(100, 20) and min(10, 80), averaged
    assert scores["worst-of-all"] == 7.5  # worst-of's 5 in episode 0, random's 10 in episode 1
    assert scores["average"] == pytest.approx((100 + 55 + 50) / 3) and scores["attack-average"] == 52.5


def test_summary_json_is_strict_json_with_a_null_std_for_one_run() -> None:
    two, one = aggregate([fake_run("a0", "none", 0, 1000, {"random": 900}),
                          fake_run("a1", "none", 1, 800, {"random": 700}),
                          fake_run("b0", "bdr", 0, 1000, {"random": 1000})])
    assert json.loads(json.dumps(summary_json(two), allow_nan=False))["scores"]["random"]["std"] == 100
    assert json.loads(json.dumps(summary_json(one), allow_nan=False))["scores"]["random"] == {
        "mean": 1000, "std": None, "per_run": [1000]}


def test_methods_sharing_a_name_are_told_apart_by_their_config() -> None:
    runs = [fake_run("w1", "bdr", 0, 1000, {"random": 900}), fake_run("w2", "bdr", 0, 1000, {"random": 900})]
    runs[1].group = group_key(TrainConfig(env_id=PENDULUM, defense="bdr", bin_width=0.1).resolved(), None)
    assert [s.method for s in aggregate(runs)] == ["bdr (bin_width=0.05)", "bdr (bin_width=0.1)"]


def test_table_bolds_every_score_within_five_percent_of_the_best() -> None:
    rows = {"SAC": {"natural": (1000.0, 0.0), "min-q": (736.0, 317.0)},
            "SAC-TIRL-BDR": {"natural": (960.0, 5.0), "min-q": (963.0, 52.0)},
            "SAC-TIRL-VQ": {"natural": (940.0, 1.0)}}
    table = markdown_table(rows).splitlines()
    assert table[0] == "| Method | Natural | Min Q |"
    assert table[2] == "| SAC | **1000 ± 0** | 736 ± 317 |"
    assert table[3] == "| SAC-TIRL-BDR | **960 ± 5** | **963 ± 52** |"
    assert table[4] == "| SAC-TIRL-VQ | 940 ± 1 | – |"


def test_summary_tables_use_the_papers_row_order() -> None:
    runs = [fake_run("v", "vq", 0, 900, {"min-q": 800}), fake_run("s", "none", 0, 1000, {"min-q": 300})]
    summaries = aggregate(runs)
    for s, name in zip(summaries, ("SAC-TIRL-VQ", "SAC")):
        s.method = name
    lines = summary_tables(summaries).splitlines()
    assert lines[0] == "### InvertedPendulum-v5, gray-box, eps = 0.1"
    assert lines[4].startswith("| SAC | **1000** | 300 |") and lines[5].startswith("| SAC-TIRL-VQ |")  # 1 run each


def test_near_best_handles_negative_returns_like_the_papers_reacher_rows() -> None:
    assert near_best([-3.68, -3.76, -4.46, -3.67]) == [True, True, False, True]
    assert near_best([100.0, 95.0, 94.9]) == [True, True, False]


@pytest.mark.parametrize("args, message", [
    (["--attacks", "random,fgsm"], "unknown attack 'fgsm'"),
    (["--eps", "-0.1"], "--eps must be a finite number >= 0"),
    (["--eps", "nan"], "--eps must be a finite number >= 0"),
    (["--eps", "inf"], "--eps must be a finite number >= 0"),
    (["--episodes", "0"], "--episodes must be >= 1"),
    (["--threat", "black"], "unknown --threat 'black'"),
    (["--pgd-steps", "0"], "PGD steps must be >= 1"),
    (["--defense", "bdr:0"], "bad test-time transform 'bdr:0'; valid: identity or bdr:<bin width>[:round|floor]"),
    (["--attacks", "worst-of"], "attack 'worst-of' has no gray-box form"),  # the default threat is gray
    (["--attacks", "min-q,worst-of", "--threat", "both"], "attack 'worst-of' has no gray-box form"),
])
def test_cli_bad_flags_exit_2_with_one_line(tmp_path: Path, capsys, args: list[str], message: str) -> None:
    run = untrained_run(tmp_path / "run")
    assert main(["evaluate", str(run), *args]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("tirl: error: ") and message in err
    assert not (run / "evals").exists()


@pytest.mark.parametrize("make, message", [
    (lambda p: p, "not a tirl run directory"),
    (lambda p: (p.mkdir(), RunDir(p).write_config(TrainConfig(env_id=PENDULUM).resolved()), p)[-1], "no checkpoint"),
    (lambda p: untrained_run(p, normalizer=False), "no normalizer"),
    (lambda p: untrained_run(p), "denoiser"),
])
def test_cli_bad_runs_exit_2_with_one_line(tmp_path: Path, capsys, make, message: str) -> None:
    good = untrained_run(tmp_path / "good")
    bad = make(tmp_path / "bad")
    args = ["--defense", "aed"] if message == "denoiser" else []
    assert main(["evaluate", str(good), str(bad), "--attacks", "random", "--episodes", "1", *args]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err
    assert not (good / "evals").exists()  # every run is checked before any episode is played


@pytest.mark.parametrize("defense, spec, spelled", [("bdr", "bdr:0.50", "bdr:0.5:round"),
                                                    ("none", "identity", "identity")])
def test_a_test_time_spec_of_the_agents_own_t_reproduces_its_arms(tmp_path: Path, defense: str, spec: str,
                                                                 spelled: str) -> None:
    run = untrained_run(tmp_path / "run", defense=defense)  # BDR(0.5, round)
    own = evaluate([run], QUICK)[0]
    named = evaluate([run], dataclasses.replace(QUICK, defense=spec))[0]
    assert numbers(named) == numbers(own)
    assert named.method.endswith(f"[test T: {spelled}]") and named.group != own.group
    assert (run / "evals" / spelled / "natural.json").exists()  # one spelling for library and CLI callers


def test_cli_test_time_spec_files_its_arms_under_its_canonical_name(tmp_path: Path, capsys) -> None:
    run = untrained_run(tmp_path / "run", defense="bdr")
    assert main(["evaluate", str(run), "--attacks", "random", "--episodes", "2", "--max-steps", "10",
                 "--defense", "bdr:0.10:floor"]) == 0
    assert "| SAC-TIRL-BDR [test T: bdr:0.1:floor] |" in capsys.readouterr().out
    arm = json.loads((run / "evals" / "bdr:0.1:floor" / "random-gray-eps0.3.json").read_text())
    assert arm["defense"] == "bdr:0.1:floor" and arm["certified"] is not None  # BDR's certificate, at bW 0.1


def test_cli_natural_only_prints_the_clean_table(tmp_path: Path, capsys) -> None:
    run = untrained_run(tmp_path / "run")
    assert main(["evaluate", str(run), "--attacks", "natural", "--episodes", "2", "--max-steps", "10"]) == 0
    out = capsys.readouterr().out
    assert "### InvertedPendulum-v5, clean" in out and "| Method | Natural |" in out


def test_cli_prints_a_table_and_writes_the_arms(tmp_path: Path, capsys) -> None:
    runs = [untrained_run(tmp_path / f"s{seed}", seed=seed) for seed in (0, 1)]
    rc = main(["evaluate", *map(str, runs), "--attacks", "random,min-q", "--episodes", "2", "--max-steps", "20",
               "--threat", "both", "--pgd-steps", "3"])
    out = capsys.readouterr().out
    assert rc == 0
    assert "### InvertedPendulum-v5, gray-box, eps = 0.3" in out and "white-box" in out
    assert "| Method | Natural | Random | Min Q | Average | Worst |" in out
    assert (runs[1] / "evals" / "min-q-white-eps0.3-steps3.json").exists()
