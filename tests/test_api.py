"""The Python API (tirl.load / Agent.predict / tirl.evaluate) and where evaluations write: never into a
shipped agent (agents/ stays as committed), into the run for a run you trained, or to --out."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import tirl
from tirl.attacks import ATTACKS
from tirl.cli import main
from tirl.errors import UsageError
from tirl.run import output_dir, prepare_output

ROOT = Path(__file__).parents[1]
SHIPPED = ROOT / "agents" / "InvertedPendulum-v5" / "vq"
CAP = 40  # steps per episode: enough to compare, short enough for a shared machine
STRONGEST = [a for a in ("worst-of",) if a in ATTACKS]  # the strongest attack, once it is registered


@pytest.fixture(autouse=True)
def user_cache(tmp_path: Path, monkeypatch) -> Path:
    """A private per-user cache, so the tests see exactly what evaluation writes there."""
    cache = tmp_path / "cache"
    monkeypatch.setenv("XDG_CACHE_HOME", str(cache))
    return cache


def agents_status() -> str:
    return subprocess.run(["git", "status", "--porcelain", "agents/"], cwd=ROOT, capture_output=True, text=True,
                          check=True).stdout


def test_import_tirl_is_cheap() -> None:
    code = "import sys, tirl; assert 'torch' not in sys.modules, 'import tirl imported torch'; tirl.load"
    subprocess.run([sys.executable, "-c", code], check=True)


def test_predict_plays_the_episodes_evaluate_scores(one_thread) -> None:
    """Raw gymnasium observations in, env actions out: the return predict earns on gymnasium.make's env
    from seed 12345 + i is the natural return tirl.evaluate reports for episode i."""
    agent = tirl.load(SHIPPED)
    res = tirl.evaluate(agent, attacks=[], episodes=2, max_steps=CAP)
    env = gym.make(agent.env_id)
    for i, expected in enumerate(res.evaluations[0].natural.returns):
        obs, _ = env.reset(seed=12345 + i)
        total = 0.0
        for _ in range(CAP):
            action = agent.predict(obs)
            assert action.shape == env.action_space.shape and env.action_space.contains(action)
            obs, r, terminated, truncated, _ = env.step(action)
            total += float(r)
            if terminated or truncated:
                break
        assert total == pytest.approx(expected)
    assert agent.predict(np.stack([obs, obs])).shape == (2, *env.action_space.shape)


def test_readme_example_writes_no_files_and_prints_the_cli_table(user_cache: Path, capsys, one_thread) -> None:
    agent = tirl.load(SHIPPED)
    res = tirl.evaluate(agent, attacks=["min-q", *STRONGEST], eps=0.075, episodes=2, max_steps=CAP)
    assert not list(user_cache.rglob("*.json")) and agents_status() == ""
    table = res.table()
    assert "SAC-TIRL-VQ" in table and "Min Q" in table and "eps = 0.075" in table
    rows = res.to_json()
    assert {r["threat"] for r in rows} == {"gray"} | ({"white"} if STRONGEST else set())  # worst-of: white-box
    gray = next(r for r in rows if r["threat"] == "gray")
    assert gray["runs"] == [str(SHIPPED)] and len(gray["scores"]["min-q"]["per_run"]) == 1
    frame = res.to_pandas()
    assert set(frame["column"]) >= {"Natural", "Min Q"} and len(frame) == sum(len(r["scores"]) for r in rows)
    assert main(["evaluate", str(SHIPPED), "--attacks", "min-q", "--eps", "0.075", "--episodes", "2",
                 "--max-steps", str(CAP)]) == 0
    cli = capsys.readouterr().out
    assert cli.strip() == tirl.evaluate(agent, attacks=["min-q"], threat="gray", eps=0.075, episodes=2,
                                        max_steps=CAP).table().strip()


def test_to_pandas_without_pandas_says_what_to_install(monkeypatch, one_thread) -> None:
    res = tirl.evaluate(tirl.load(SHIPPED), attacks=[], episodes=1, max_steps=5)
    monkeypatch.setitem(sys.modules, "pandas", None)
    with pytest.raises(UsageError, match="pip install pandas"):
        res.to_pandas()


def test_evaluating_and_certifying_shipped_agents_leaves_agents_unchanged(user_cache: Path, one_thread) -> None:
    assert main(["evaluate", str(SHIPPED), "--attacks", "random", "--episodes", "1", "--max-steps", "10"]) == 0
    assert main(["certify", str(SHIPPED), "--episodes", "1", "--max-steps", "10"]) == 0
    assert agents_status() == ""
    out = output_dir(SHIPPED)
    assert out.is_relative_to(user_cache / "tirl")
    assert (out / "evals" / "natural.json").exists() and list((out / "certificates").glob("eps*.json"))


def test_a_trained_run_is_evaluated_in_place_and_out_redirects(tmp_path: Path, one_thread) -> None:
    run = tmp_path / "mine"
    shutil.copytree(SHIPPED, run, ignore=shutil.ignore_patterns("provenance.json"))  # as `tirl train` leaves it
    assert output_dir(run) == run
    assert main(["evaluate", str(run), "--attacks", "random", "--episodes", "1", "--max-steps", "10"]) == 0
    assert json.loads((run / "evals" / "random-gray-eps0.3.json").read_text())["returns"]
    assert main(["evaluate", str(run), "--attacks", "random", "--episodes", "1", "--max-steps", "10",
                 "--out", str(tmp_path / "elsewhere")]) == 0
    assert (tmp_path / "elsewhere" / "mine" / "evals" / "natural.json").exists()
    assert main(["certify", str(run), "--episodes", "1", "--max-steps", "10", "--out", str(tmp_path / "c")]) == 0
    assert list((tmp_path / "c" / "mine" / "certificates").glob("eps*.json"))


def test_output_directory_reuses_the_shipped_attackers(tmp_path: Path) -> None:
    out = prepare_output(SHIPPED, tmp_path / "out")
    shipped = sorted(p.name for p in (SHIPPED / "attackers").iterdir())
    assert shipped and sorted(p.name for p in (out / "attackers").iterdir()) == shipped
    for name in shipped:
        assert (out / "attackers" / name).read_bytes() == (SHIPPED / "attackers" / name).read_bytes()
    assert agents_status() == ""


def test_out_refuses_runs_that_would_share_a_directory(tmp_path: Path, capsys) -> None:
    code = main(["evaluate", str(SHIPPED), str(ROOT / "agents" / "Hopper-v5" / "vq"), "--episodes", "1",
                 "--out", str(tmp_path)])
    assert code == 2 and "share an output directory (vq)" in capsys.readouterr().err


def test_training_a_grid_and_its_report_are_each_a_line_of_python(tmp_path, one_thread) -> None:
    """README, Python API: what `tirl train`, `tirl grid run` and `tirl report` do, from a notebook."""
    from tirl import train
    from tirl.experiments.grid import expand
    from tirl.experiments.scheduler import run_plan
    from tirl.experiments.store import open_existing
    from tirl.report import load_results, render
    from tirl.run import TrainConfig

    config = TrainConfig(env_id="InvertedPendulum-v5", defense="bdr", steps=300, warmup_steps=200, eval_every=300,
                         eval_episodes=1, replay_size=1000)
    summary = train.start(config, str(tmp_path / "ip-bdr"), progress=False).train()
    assert summary["steps"] == 300 and tirl.load(str(tmp_path / "ip-bdr")).config.defense == "bdr"
    db = tmp_path / "tirl.db"
    counts = run_plan(expand(ROOT / "grids" / "tiny.yaml", tmp_path / "grid", seeds=[0]), db, log=lambda line: None)
    assert counts == {"skipped": 0, "done": 8, "failed": 0, "blocked": 0}  # 2 runs, their 3 cells each
    rows = [line.split("|")[1].strip() for line in render(load_results(open_existing(db)), "md").splitlines()
            if line.startswith("| SAC")]
    assert {"SAC", "SAC-TIRL-BDR"} <= set(rows)
