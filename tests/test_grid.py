"""Experiment grids end to end: the tiny grid on the local and Ray backends, SIGKILL and resume, bad files."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tirl.cli import main
from tirl.experiments.grid import expand, run_grid, status_lines
from tirl.experiments.jobs import run_job
from tirl.experiments.store import Store

ROOT = Path(__file__).resolve().parents[1]
TINY = ROOT / "grids" / "tiny.yaml"
TIRL = [sys.executable, "-m", "tirl.cli"]
CELLS = 4 * 3  # 4 runs x (natural, random, action-diff) at one threat and eps


def grid_run(tmp: Path, name: str, *extra: str) -> int:
    """`tirl grid run` of the tiny grid in this process (its workers are fresh processes)."""
    return main(["grid", "run", str(TINY), "--db", str(tmp / f"{name}.db"), "--root", str(tmp / name), *extra])


def result_rows(db: Path) -> list[tuple]:
    return [(r["run"], r["attack"], r["threat"], r["eps"], r["episodes"], tuple(r["returns"]), r["action_diff"])
            for r in Store(db).evaluations()]


@pytest.fixture(scope="module")
def local(tmp_path_factory) -> Path:
    """The tiny grid run once on the local backend with 2 workers; its database."""
    tmp = tmp_path_factory.mktemp("local")
    assert grid_run(tmp, "local", "--workers", "2") == 0
    return tmp / "local.db"


def test_tiny_grid_local_complete_and_rerun_is_a_no_op(local, capsys):
    store = Store(local)
    runs = store.runs()
    assert len(runs) == 4 and {r["status"] for r in runs} == {"done"}
    assert all(r["steps"] == 200 and r["steps_per_s"] > 0 and Path(r["checkpoint"]).is_dir() for r in runs)
    rows = store.evaluations()
    assert len(rows) == CELLS and all(len(r["returns"]) == 2 for r in rows)
    before = [(r["id"], r["updated"]) for r in rows]
    capsys.readouterr()
    assert grid_run(local.parent, "local") == 0
    assert "16 jobs: 0 run, 16 already done, 0 failed" in capsys.readouterr().out
    assert [(r["id"], r["updated"]) for r in Store(local).evaluations()] == before


def test_tiny_grid_ray_matches_local(local, tmp_path):
    pytest.importorskip("ray")
    assert grid_run(tmp_path, "ray", "--backend", "ray", "--workers", "2") == 0
    assert result_rows(tmp_path / "ray.db") == result_rows(local)


def test_sigkill_mid_grid_then_rerun_completes_without_duplicates(local, tmp_path):
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    db = tmp_path / "kill.db"
    runner = subprocess.Popen([*TIRL, "grid", "run", str(TINY), "--db", str(db), "--root", str(tmp_path / "kill"),
                               "--workers", "2"],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    deadline = time.time() + 120
    while not list((tmp_path / "kill").glob("*/*/checkpoints/latest.json")) and time.time() < deadline:
        time.sleep(0.02)
    runner.send_signal(signal.SIGKILL)  # mid-way: the first run has a checkpoint, nothing is evaluated yet
    runner.wait()
    store = Store(db)
    assert any(r["status"] == "running" for r in store.runs())
    assert len(store.evaluations()) < CELLS
    plan, stale = expand(TINY, tmp_path / "kill"), False
    for _ in range(100):  # the orphaned worker notices its parent is gone and exits
        stale = any("running (stale" in line for line in status_lines(plan, store))
        if stale:
            break
        time.sleep(0.1)
    assert stale
    assert grid_run(tmp_path, "kill", "--workers", "2") == 0
    runs = store.runs()
    assert {r["status"] for r in runs} == {"done"} and all(r["steps"] == 200 for r in runs)
    rows = result_rows(db)
    keys = [row[:5] for row in rows]
    assert len(keys) == len(set(keys)) == CELLS
    assert sorted(keys) == sorted(row[:5] for row in result_rows(local))


class Finished:
    def __init__(self, outcome):
        self.outcome = outcome


class InlineBackend:
    """Runs each job in this process at submit time (for tests of scheduling and failures)."""

    def submit(self, job, db):
        return Finished(run_job(job, db))

    def wait(self, handles, timeout):
        return [(h, h.outcome) for h in handles]

    def close(self):
        pass


def test_failed_job_blocks_its_evaluations_and_status_shows_the_error(tmp_path, capsys):
    grid = tmp_path / "one.yaml"
    grid.write_text(TINY.read_text().replace("bdr: {bin_width: 0.05}", "").replace("seeds: [0, 1]", "seeds: [0]"))
    plan = expand(grid, tmp_path / "runs")
    run_dir = Path(plan.train[0].run_dir)
    run_dir.mkdir(parents=True)
    (run_dir / "stray.txt").write_text("not a run")  # training refuses a non-empty foreign directory
    counts = run_grid(plan, Store(tmp_path / "t.db"), InlineBackend(), lambda line: None)
    assert counts == {"skipped": 0, "done": 0, "failed": 1, "blocked": 3}
    assert main(["grid", "status", str(grid), "--db", str(tmp_path / "t.db"), "--root", str(tmp_path / "runs")]) == 0
    out = capsys.readouterr().out
    assert "training: 0 done, 0 running, 1 failed, 0 pending" in out
    assert "failed   train InvertedPendulum-v5 none seed=0: UsageError:" in out and "not empty" in out


@pytest.mark.parametrize("text, named", [
    ("defenses: {bdr: {bin_wdith: 0.1}}\nenvs: [Hopper-v5]\nseeds: [0]", ["'bin_wdith'", "bin_width, bdr_mode"]),
    ("defenses: {none: {}}\nenvs: [Hopper-v5]\nseed: [0]", ["'seed'", "seeds"]),
    ("defenses: {none: {}}\nenvs: [Hopper-v5]\nseeds: [0]\nevaluate: {eps_list: [0.1]}", ["'eps_list'", "eps"]),
    ("defenses: {none: {}}\nenvs: [Hopper-v5]\nseeds: [0]\ntrain: {stepz: 5}", ["'stepz'", "steps"]),
    ("defenses: {none: {}}\nenvs: [Hopper-v5]\nseeds: [0]\nevaluate: {attacks: [min-qq]}", ["'min-qq'", "min-q"]),
    ("defenses: {none: {}\nenvs: [Hopper-v5]", ["not valid YAML"]),
])
def test_malformed_grid_is_one_line_naming_the_key_exit_2(tmp_path, capsys, text, named):
    grid = tmp_path / "bad.yaml"
    grid.write_text(text)
    assert main(["grid", "run", str(grid), "--db", str(tmp_path / "t.db")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("tirl: error: ")
    assert all(word in err for word in named), err
    assert not (tmp_path / "t.db").exists()


def test_unknown_backend_is_exit_2_before_anything_is_written(tmp_path, capsys):
    assert main(["grid", "run", str(TINY), "--backend", "slurm", "--db", str(tmp_path / "t.db")]) == 2
    assert "unknown --backend 'slurm'; valid: local, ray" in capsys.readouterr().err
    assert not (tmp_path / "t.db").exists()


def test_shipped_grids_expand_and_share_cells(tmp_path):
    plans = {name: expand(ROOT / "grids" / f"{name}.yaml", tmp_path) for name in
             ("paper-main", "ablation-bw-hopper", "ablation-k-reacher", "tiny")}
    assert len(plans["paper-main"].train) == 5 * 3 * 5  # envs x (SAC, BDR, VQ) x seeds
    assert len(plans["ablation-bw-hopper"].train) == (1 + 5) * 3
    assert len(plans["ablation-k-reacher"].train) == (1 + 5) * 3
    main_runs = {j.hash for j in plans["paper-main"].train}
    for name in ("ablation-bw-hopper", "ablation-k-reacher"):  # the preset bW / K and SAC runs are the main grid's
        assert len(main_runs & {j.hash for j in plans[name].train}) == 2 * 3
