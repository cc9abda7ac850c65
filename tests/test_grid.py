"""Experiment grids end to end: the tiny grid on the local and Ray backends, SIGKILL and resume, bad files; blocks,
include and overrides; the committed grids against the jobs of the 43 files they replaced and the results database."""

from __future__ import annotations

import json
import os
import re
import shlex
import shutil
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tirl.cli import build_parser, main
from tirl.commands.grid import plan_of
from tirl.errors import UsageError
from tirl.experiments.grid import expand, grid_blocks, parse_seeds, parse_set
from tirl.experiments.jobs import run_job
from tirl.experiments.scheduler import run_grid, status_lines
from tirl.experiments.store import Store
from tirl.report.results import load_results
from tirl.run import RunDir

ROOT = Path(__file__).resolve().parents[1]
TINY = ROOT / "grids" / "tiny.yaml"
TIRL = [sys.executable, "-m", "tirl.cli"]
CELLS = 4 * 3  # 4 runs x (natural, random, action-diff) at one threat and eps


def grid_run(tmp: Path, name: str, *extra: str) -> int:
    """`tirl grid run` of the tiny grid in this process (its workers are fresh processes)."""
    return main(["grid", "run", str(TINY), "--db", str(tmp / f"{name}.db"), "--root", str(tmp / name), *extra])


def hashes(plan) -> dict[str, set[str]]:
    """Every job hash of a plan, by kind."""
    return {kind: {j.hash for j in getattr(plan, kind)} for kind in ("train", "denoise", "evaluate", "certify")}


def result_rows(db: Path) -> list[tuple]:
    return [(r["run"], r["attack"], r["threat"], r["eps"], r["episodes"], tuple(r["returns"]), r["action_diff"])
            for r in Store(db).evaluations()]


def wait_for(condition, what: str, limit_s: float = 600.0) -> None:
    """Poll until condition() holds; fail naming what never happened within a limit no loaded machine reaches."""
    deadline = time.monotonic() + limit_s
    while not condition():
        assert time.monotonic() < deadline, f"{what}: not within {limit_s:.0f} s"
        time.sleep(0.05)


def overlapped(rows: list[dict]) -> bool:
    """Whether two jobs of different processes were at work at the same time (finish - wall time to finish)."""
    spans = [(r["owner"], r["updated"] - r["wall_s"], r["updated"]) for r in rows]
    return any(a[0] != b[0] and a[1] < b[2] and b[1] < a[2] for a in spans for b in spans)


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
    assert overlapped(runs)  # the two workers trained at once, writing to one database
    rows = store.evaluations()
    assert len(rows) == CELLS and all(len(r["returns"]) == 2 for r in rows)
    assert {(r["attack"], r["revision"]) for r in rows} == {("natural", 0), ("random", 0), ("action-diff", 1)}
    before = [(r["id"], r["updated"]) for r in rows]
    capsys.readouterr()
    assert grid_run(local.parent, "local") == 0
    assert "16 jobs: 0 run, 16 already done, 0 failed" in capsys.readouterr().out
    assert [(r["id"], r["updated"]) for r in Store(local).evaluations()] == before


def test_a_grid_keeps_each_runs_training_curve_and_fills_in_one_it_lacks(local, tmp_path):
    db = tmp_path / "curves.db"
    with sqlite3.connect(local) as source, sqlite3.connect(db) as copy:
        source.backup(copy)
    runs = Store(db).runs()
    curves = {r["hash"]: json.loads(r["curve"]) for r in runs}
    assert all(curves[r["hash"]] == RunDir(Path(r["run_dir"])).curve() for r in runs)
    assert all([step for step, _ in c] == [200] for c in curves.values())  # tiny.yaml: eval_every 200, 200 steps
    with sqlite3.connect(db) as raw:  # as a run trained before the database kept curves
        raw.execute("UPDATE runs SET curve = NULL WHERE hash = ?", (runs[0]["hash"],))
    assert main(["grid", "run", str(TINY), "--db", str(db), "--root", str(tmp_path / "runs")]) == 0
    assert {r["hash"]: json.loads(r["curve"]) for r in Store(db).runs()} == curves


def test_a_superset_grid_into_the_same_database_skips_the_shared_jobs_and_keeps_their_rows(local, tmp_path, capsys):
    db = tmp_path / "superset.db"
    with sqlite3.connect(local) as source, sqlite3.connect(db) as copy:
        source.backup(copy)
    superset = write(tmp_path, "superset.yaml", f"name: superset\ninclude: [{TINY}]\n"
                     "evaluate: {attacks: [random, action-diff, min-q]}\n")  # tiny's jobs and 4 Min Q ones
    shared = hashes(expand(TINY, tmp_path))
    assert all(shared[k] <= hashes(expand(superset, tmp_path))[k] for k in shared)
    before = {r["id"]: r for r in Store(db).evaluations()}
    runs = Store(db).runs()
    capsys.readouterr()
    assert main(["grid", "run", str(superset), "--db", str(db), "--root", str(tmp_path / "runs")]) == 0
    assert "grid superset: 20 jobs: 4 run, 16 already done, 0 failed" in capsys.readouterr().out
    after = {r["id"]: r for r in Store(db).evaluations()}
    assert {i: after[i] for i in before} == before and Store(db).runs() == runs
    assert sorted(r["attack"] for i, r in after.items() if i not in before) == ["min-q"] * 4


def test_cells_a_fix_supersedes_are_recomputed_where_the_run_is_at_hand_and_the_old_rows_kept(local, tmp_path, capsys):
    db = tmp_path / "old.db"
    with sqlite3.connect(local) as source, sqlite3.connect(db) as copy:
        source.backup(copy)
        copy.execute("UPDATE evaluations SET revision = NULL WHERE attack = 'action-diff'")  # as before its fix
    before = {(r["run"], r["attack"]): r for r in Store(db).evaluations()}
    assert main(["grid", "status", str(TINY), "--db", str(db)]) == 0
    assert "cells stored: 12 of 12 (2 superseded by a later fix to their attack" in capsys.readouterr().out
    bdr = {r["hash"] for r in Store(db).runs() if r["defense"] == "bdr"}
    capsys.readouterr()
    assert main(["grid", "run", str(TINY), "--db", str(db), "--root", str(tmp_path / "runs")]) == 0
    out, log = capsys.readouterr()
    assert log.count("1 superseded cell, to be recomputed") == 2 and "2 run, 14 already done" in out  # BDR's Action Diff
    after = {(r["run"], r["attack"]): r for r in Store(db).evaluations()}
    for key, row in after.items():
        if key[1] == "action-diff" and key[0] in bdr:  # recomputed at the current revision, on the same episodes
            assert row["revision"] == 1 and row["updated"] > before[key]["updated"]
            assert row["returns"] == before[key]["returns"]  # this fix does not move these tiny agents' returns
        else:
            assert row == before[key]  # SAC has no T: its gray-box Action Diff was never wrong
    capsys.readouterr()
    assert main(["grid", "status", str(TINY), "--db", str(local)]) == 0
    assert "evaluation cells stored: 12 of 12\n" in capsys.readouterr().out
    kept = Store(db).superseded_evaluations()
    assert sorted(r["run"] for r in kept) == sorted(bdr) and all(r["revision"] is None for r in kept)
    assert main(["grid", "run", str(TINY), "--db", str(db), "--root", str(tmp_path / "runs")]) == 0
    assert "16 already done" in capsys.readouterr().out and len(Store(db).superseded_evaluations()) == 2


def test_retrain_lost_trains_a_run_whose_directory_is_gone_again_and_redoes_its_cells(local, tmp_path, capsys):
    db = tmp_path / "lost.db"
    with sqlite3.connect(local) as source, sqlite3.connect(db) as copy:
        source.backup(copy)
        lost = copy.execute("SELECT hash FROM runs ORDER BY hash LIMIT 1").fetchone()[0]
        copy.execute("UPDATE runs SET run_dir = ?, checkpoint = ? WHERE hash = ?",  # as on a machine without it
                     (str(tmp_path / "gone"), str(tmp_path / "gone" / "checkpoints"), lost))
    before = {(r["run"], r["attack"]): r for r in Store(db).evaluations()}
    assert main(["grid", "status", str(TINY), "--db", str(db), "--root", str(tmp_path / "runs")]) == 0
    assert "finished runs whose directories are gone: 1 (" in capsys.readouterr().out
    assert main(["grid", "run", str(TINY), "--db", str(db), "--root", str(tmp_path / "runs")]) == 0
    assert "16 already done" in capsys.readouterr().out  # without the flag a lost run stays as it was
    assert main(["grid", "run", str(TINY), "--db", str(db), "--root", str(tmp_path / "runs"), "--retrain-lost"]) == 0
    out, log = capsys.readouterr()
    assert "4 run, 12 already done" in out and "its 3 stored cells set aside" in log  # the run and its 3 cells
    run = next(r for r in Store(db).runs() if r["hash"] == lost)
    assert run["status"] == "done" and Path(run["run_dir"]).parent == tmp_path / "runs" / "tiny"
    assert Path(run["checkpoint"]).is_dir() and run["steps"] == 200
    after = {(r["run"], r["attack"]): r for r in Store(db).evaluations()}
    assert after.keys() == before.keys()
    for key, row in after.items():
        if key[0] == lost:  # redone on the new agent: one machine and version train it bit for bit again
            assert row["updated"] > before[key]["updated"] and row["returns"] == before[key]["returns"]
        else:
            assert row == before[key]
    kept = Store(db).superseded_evaluations()
    assert sorted(r["attack"] for r in kept) == ["action-diff", "natural", "random"]
    assert all(r["run"] == lost and r["reason"] == "retrained" for r in kept)
    assert load_results(Store(db)).replaced == []  # no fix's before-and-after
    assert main(["grid", "run", str(TINY), "--db", str(db), "--root", str(tmp_path / "runs"), "--retrain-lost"]) == 0
    assert "16 already done" in capsys.readouterr().out  # found where it was trained again
    assert main(["grid", "status", str(TINY), "--db", str(db), "--root", str(tmp_path / "runs")]) == 0
    assert "directories are gone" not in capsys.readouterr().out


def test_retrain_lost_resumes_a_checkpoint_the_database_lost_track_of(local, tmp_path, capsys):
    db = tmp_path / "reverted.db"
    with sqlite3.connect(local) as source, sqlite3.connect(db) as copy:
        source.backup(copy)
        lost, where = copy.execute("SELECT hash, run_dir FROM runs ORDER BY hash LIMIT 1").fetchone()
        copy.execute("UPDATE runs SET run_dir = ?, checkpoint = ? WHERE hash = ?",
                     (str(tmp_path / "gone"), str(tmp_path / "gone" / "checkpoints"), lost))
    fresh = tmp_path / "runs" / "tiny" / Path(where).name  # where a stop left a retraining the database forgot
    shutil.copytree(where, fresh)
    before = {(r["run"], r["attack"]): r for r in Store(db).evaluations()}
    assert main(["grid", "run", str(TINY), "--db", str(db), "--root", str(tmp_path / "runs"), "--retrain-lost"]) == 0
    out, log = capsys.readouterr()
    assert f"to be trained again from the checkpoint found there in {fresh}" in log and "4 run, 12 already done" in out
    run = next(r for r in Store(db).runs() if r["hash"] == lost)
    assert run["status"] == "done" and run["run_dir"] == str(fresh) and run["steps"] == 200
    after = {(r["run"], r["attack"]): r for r in Store(db).evaluations()}
    assert all(after[k]["returns"] == before[k]["returns"] for k in before)  # the same agent, evaluated again


def test_retrain_lost_keeps_a_lost_run_whose_cells_other_blocks_hold(local, tmp_path, capsys):
    db = tmp_path / "shared.db"
    with sqlite3.connect(local) as source, sqlite3.connect(db) as copy:
        source.backup(copy)
        lost = copy.execute("SELECT hash FROM runs ORDER BY hash LIMIT 1").fetchone()[0]
        copy.execute("UPDATE runs SET run_dir = ?, checkpoint = ? WHERE hash = ?",
                     (str(tmp_path / "gone"), str(tmp_path / "gone" / "checkpoints"), lost))
    part = write(tmp_path, "part.yaml", TINY.read_text().replace("[random, action-diff]", "[random]"))
    before, runs = Store(db).evaluations(), Store(db).runs()
    assert main(["grid", "status", str(part), "--db", str(db), "--root", str(tmp_path / "runs")]) == 0
    assert "--retrain-lost` trains 0 of them again, and keeps the 1 whose" in capsys.readouterr().out
    assert main(["grid", "run", str(part), "--db", str(db), "--root", str(tmp_path / "runs"), "--retrain-lost"]) == 0
    out, log = capsys.readouterr()
    assert "1 of its stored results come from blocks or grids outside this plan" in log  # its Action Diff cell
    assert "12 already done" in out and "set aside" not in log
    assert Store(db).evaluations() == before and Store(db).runs() == runs and Store(db).superseded_evaluations() == []


def test_tiny_grid_ray_matches_local(local, tmp_path):
    assert grid_run(tmp_path, "ray", "--backend", "ray", "--workers", "2") == 0
    assert result_rows(tmp_path / "ray.db") == result_rows(local)


def test_sigkill_mid_grid_then_rerun_completes_without_duplicates(tmp_path):
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    db, grid = tmp_path / "kill.db", tmp_path / "tiny.yaml"
    grid.write_text(TINY.read_text().replace("steps: 200", "steps: 800"))  # long enough to be killed mid-run
    runner = subprocess.Popen([*TIRL, "grid", "run", str(grid), "--db", str(db), "--root", str(tmp_path / "kill"),
                               "--workers", "2"],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    store = Store(db)

    def running() -> set[str]:
        assert runner.poll() is None, "the grid finished before it could be killed mid-run"
        return {r["owner"] for r in store.runs() if r["status"] == "running"} if db.exists() else set()

    wait_for(lambda: len(running()) == 2, "two workers training at once")
    wait_for(lambda: list((tmp_path / "kill").glob("*/*/checkpoints/latest.json")), "a first checkpoint")
    runner.send_signal(signal.SIGKILL)  # mid-way: the first run has a checkpoint, nothing is evaluated yet
    runner.wait()
    assert any(r["status"] == "running" for r in store.runs())
    assert len(store.evaluations()) < CELLS
    plan = expand(grid, tmp_path / "kill")  # the orphaned workers notice their parent is gone and exit:
    wait_for(lambda: any("running (stale" in line for line in status_lines(plan, store)), "a stale claim")
    assert any(re.search(r"train .*: checkpoint at step [1-7]00 of 800\b", line) for line in status_lines(plan, store))
    assert main(["grid", "run", str(grid), "--db", str(db), "--root", str(tmp_path / "kill"), "--workers", "2"]) == 0
    runs = store.runs()
    assert {r["status"] for r in runs} == {"done"} and all(r["steps"] == 800 for r in runs)
    keys = [row[:5] for row in result_rows(db)]
    assert len(keys) == len(set(keys)) == CELLS
    assert set(keys) == {(j.run, j.attack, t, e, j.episodes) for j in plan.evaluate for t, e in j.cells}


class Finished:
    def __init__(self, outcome):
        self.outcome = outcome


class InlineBackend:
    """Runs each job in this process at submit time (for tests of scheduling and failures)."""

    workers = 1

    def submit(self, job, db):
        return Finished(run_job(job, db))

    def wait(self, handles, timeout):
        return [(h, h.outcome) for h in handles]

    def close(self):
        pass


class RecordingBackend(InlineBackend):
    """Records the order jobs are submitted in and reports each done without running it."""

    def __init__(self):
        self.order = []

    def submit(self, job, db):
        self.order.append(job)
        return Finished(("done", ""))


def test_scheduler_evaluates_a_finished_run_before_training_the_next(tmp_path):
    plan, backend = expand(TINY, tmp_path), RecordingBackend()
    run_grid(plan, Store(tmp_path / "t.db"), backend, log=lambda line: None)
    kinds = [(type(j).__name__, j.run if hasattr(j, "run") else j.hash) for j in backend.order]
    assert len(kinds) == len(plan.jobs)
    per_run = 1 + 3  # a training job, then its natural, random and action-diff evaluations
    for i, run in enumerate(plan.train):
        assert kinds[i * per_run] == ("TrainJob", run.hash)
        assert kinds[i * per_run + 1:(i + 1) * per_run] == [("EvalJob", run.hash)] * 3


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
    ("defenses: {none: {}}\nenvs: [Hopper-v5]\nseeds: [0]\ndenoisers: [ae]", ["'ae'", "aed, vaed"]),
    ("defenses: {none: {}}\nenvs: [Hopper-v5]\nseeds: [0]\ndenoisers: {aed: {epoch: 2}}", ["'epoch'", "epochs"]),
    ("defenses: {none: {}}\nenvs: [Hopper-v5]\nseeds: [0]\ntest_transforms: [bdr:0]", ["'bdr:0'", "bdr:<bin width>"]),
    ("defenses: {none: {}}\nenvs: [Hopper-v5]\nseeds: [0]\ntest_transforms: []", ["test_transforms must be"]),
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


GRIDS = ROOT / "grids"
IP, REACHER, HOPPER = (GRIDS / "results" / f"{name}.yaml" for name in ("inverted-pendulum", "reacher", "hopper"))


def test_shipped_grids_expand_and_share_cells(tmp_path):
    plans = {name: expand(GRIDS / "paper" / f"{name}.yaml", tmp_path) for name in
             ("tables-2-3", "ablation-bw", "ablation-k")}
    assert len(plans["tables-2-3"].train) == 5 * 3 * 5  # envs x (SAC, BDR, VQ) x seeds
    assert len(plans["ablation-bw"].train) == (1 + 5) * 3
    assert len(plans["ablation-k"].train) == (1 + 5) * 3
    main_runs = {j.hash for j in plans["tables-2-3"].train}
    for name in ("ablation-bw", "ablation-k"):  # the preset bW / K and SAC runs are the main grid's
        assert len(main_runs & {j.hash for j in plans[name].train}) == 2 * 3


def test_the_larger_tasks_grid_plans_the_three_larger_tasks_at_their_preset_eps(tmp_path):
    plan = expand(GRIDS / "results" / "larger-tasks.yaml", tmp_path)
    env_of = {j.hash: j.config["env_id"] for j in plan.train}
    assert sorted((j.config["env_id"], j.config["defense"]) for j in plan.train) == sorted(
        (env, d) for env in ("Walker2d-v5", "HalfCheetah-v5", "Ant-v5") for d in ("none", "bdr", "vq"))
    assert {(env_of[j.run], eps) for j in plan.evaluate for _, eps in j.cells if eps} == {
        ("Walker2d-v5", 0.05), ("HalfCheetah-v5", 0.15), ("Ant-v5", 0.15)}


@pytest.mark.parametrize("grid, table, beside, shared", [
    (IP, "main", "adaptive", "all"), (IP, "main", "pgd50", "all"), (IP, "main", "full-budget", "all"),
    (IP, "robust", "robust-adaptive", "all"), (IP, "paper-budget", "paper-budget-adaptive", "all"),
    (IP, "paper-budget", "paper-budget-pgd50", "all"), (IP, "paper-budget", "official-eval", "all"),
    (IP, "paper-budget", "denoisers-half-clean", "all"), (IP, "paper-budget", "denoisers-official", "all"),
    (IP, "official-stats", "official-stats-adaptive", "all"),
    (IP, "official-stats-seeds", "official-stats-seeds-adaptive", "all"),
    (REACHER, "main", "adaptive", "all"), (REACHER, "main", "pgd50", "all"), (REACHER, "main", "full-budget", "all"),
    (REACHER, "main", "full-budget-all", "all"), (REACHER, "paper-budget", "paper-budget-adaptive", "all"),
    (REACHER, "paper-budget", "paper-budget-pgd50", "all"),
    (REACHER, "official-stats", "official-stats-adaptive", "all"),
    (REACHER, "main", "ablation", 3),  # SAC, bW 0.4, K 1e4 at seed 1
    (HOPPER, "main", "adaptive", "all"), (HOPPER, "main", "pgd50", "all"), (HOPPER, "main", "full-budget", "all"),
    (HOPPER, "main", "ablation", 2),  # SAC, bW 0.15 at seed 1
])
def test_a_block_beside_a_table_reuses_its_runs(tmp_path, grid, table, beside, shared):
    table_runs = {j.hash for j in expand(grid, tmp_path, only=[table]).train}
    beside_runs = {j.hash for j in expand(grid, tmp_path, only=[beside]).train}
    assert beside_runs <= table_runs if shared == "all" else len(beside_runs & table_runs) == shared


SETUP = ("seed", "action_range", "norm_freeze")  # what the blocks beside the IP paper-budget one change


@pytest.mark.parametrize("block, seeds, setups, denoised", [
    ("paper-budget-seeds", [2], {(2, "env", "warmup")}, True),
    ("paper-budget-seeds", [3], {(3, "env", "warmup")}, True),
    ("unit-actions", None, {(1, "unit", "warmup")}, False),
    ("official-stats", [1], {(1, "env", "never")}, True),
    ("official-stats", [2], {(2, "env", "never")}, True),
    ("official-stats-seeds", [3], {(3, "env", "never")}, True),
    ("official-stats-seeds", [4, 5], {(4, "env", "never"), (5, "env", "never")}, True),
])
def test_a_block_beside_the_paper_budget_one_changes_only_what_it_says(tmp_path, block, seeds, setups, denoised):
    def cells(block: str, seeds: list[int] | None) -> tuple[set[tuple], set[str], set[tuple], set[tuple]]:
        plan = expand(IP, tmp_path, seeds=seeds, only=[block])
        runs = {j.hash: j.config for j in plan.train if j.config["defense"] != "vq"}  # VQ: seeds 1-2 only
        evals = {(runs[e.run]["defense"], e.attack, json.dumps({**json.loads(e.options), "denoiser": None}),
                  str(e.cells)) for e in plan.evaluate if e.run in runs}
        own = {e for e in evals if '"defense"' not in e[2]}
        return ({tuple(c[k] for k in SETUP) for c in runs.values()},
                {json.dumps({**c, **dict.fromkeys(SETUP)}, sort_keys=True) for c in runs.values()}, own, evals - own)

    _, main_configs, main_own, main_denoised = cells("paper-budget", None)
    assert cells(block, seeds) == (setups, main_configs, main_own, main_denoised if denoised else set())


def test_the_reacher_official_stats_block_reruns_the_main_block_in_the_other_frame(tmp_path):
    def cells(block: str) -> tuple[dict[tuple, dict], set[tuple], set[tuple]]:
        plan = expand(REACHER, tmp_path, only=[block])
        key = {j.hash: (j.config["defense"], j.config["sa_reg"], j.config["seed"]) for j in plan.train}
        return ({key[j.hash]: {**j.config, "norm_freeze": None} for j in plan.train},
                {(key[d.run], d.defense, d.options) for d in plan.denoise},
                {(key[e.run], e.attack, str({**e.settings, "denoiser": None}), str(e.cells)) for e in plan.evaluate})

    frames = {j.config["norm_freeze"] for j in expand(REACHER, tmp_path, only=["official-stats"]).train}
    runs, denoisers, evals = cells("official-stats")
    assert frames == {"never"} and len(runs) == 20 and len(denoisers) == 10
    assert (runs, denoisers, evals) == cells("main")
    never = [parse_set("train.norm_freeze=never")]
    assert hashes(expand(REACHER, tmp_path, sets=never, only=["main"])) == hashes(
        expand(REACHER, tmp_path, only=["official-stats"]))


def test_adaptive_attacks_are_planned_only_for_the_transform_they_search(tmp_path):
    plan = expand(IP, tmp_path, only=["adaptive"])
    defense = {j.hash: j.config["defense"] for j in plan.train}
    planned = {(json.loads(j.options).get("defense", defense[j.run]), j.attack)
               for j in plan.evaluate if j.attack != "natural"}
    assert planned == {("none", "random-search"), ("aed", "random-search"), ("vaed", "random-search"),
                       ("bdr", "bin-flip"), ("bdr", "random-search"), ("vq", "codeword"), ("vq", "random-search")}
    assert {t for j in plan.evaluate if j.attack != "natural" for t, _ in j.cells} == {"white"}


def test_a_test_time_t_is_attacked_as_the_transform_it_names(tmp_path):
    grid = tmp_path / "specs.yaml"
    grid.write_text("envs: [InvertedPendulum-v5]\ndefenses: {none: {}, vq: {}}\nseeds: [0]\n"
                    "test_transforms: [bdr:0.1:floor, identity]\n"
                    "evaluate: {attacks: [bin-flip, codeword], threats: [white]}\n")
    plan = expand(grid, tmp_path)
    defense = {j.hash: j.config["defense"] for j in plan.train}
    planned = {(defense[j.run], json.loads(j.options).get("defense"), j.attack) for j in plan.evaluate}
    assert {p for p in planned if p[2] != "natural"} == {("none", "bdr:0.1:floor", "bin-flip"),
                                                         ("vq", "bdr:0.1:floor", "bin-flip"), ("vq", None, "codeword")}
    assert {p[:2] for p in planned if p[2] == "natural"} == {(d, t) for d in ("none", "vq")
                                                             for t in (None, "bdr:0.1:floor", "identity")}


FIT = "epochs=2,holdout=20,refresh_every=1"  # the denoisers' settings in DENOISED, as their variant names spell them
DENOISED = """
name: denoised
envs: [InvertedPendulum-v5]
defenses:
  none: {sa_reg: [0, 0.5]}
seeds: [0]
train: {steps: 300, warmup_steps: 150, eval_every: 300, eval_episodes: 1, checkpoint_every: 300,
        replay_size: 1000, sac: {hidden: [32, 32], batch_size: 32}}
denoisers: {aed: {epochs: 2, refresh_every: 1, holdout: 20}, vaed: {epochs: 2, refresh_every: 1, holdout: 20}}
test_transforms: [bdr:0.10:floor]
evaluate: {attacks: [random, min-q], eps: [0.3], threats: [gray], episodes: 2, max_steps: 40, options: {steps: 3}}
threads: 1
"""


def test_denoisers_test_time_ts_and_sa_in_a_grid_are_rows_of_their_own(tmp_path, capsys):
    grid = tmp_path / "denoised.yaml"
    grid.write_text(DENOISED)
    plan = expand(grid, tmp_path)
    assert [(j.defense, j.deps) for j in plan.denoise] == [("aed", (plan.train[0].hash,)),
                                                           ("vaed", (plan.train[0].hash,))]  # not for SAC-SA
    plain = tmp_path / "plain.yaml"
    plain.write_text(DENOISED.replace("denoisers:", "# denoisers:"))
    assert {j.hash for j in expand(plain, tmp_path).evaluate} < {j.hash for j in plan.evaluate}
    db = tmp_path / "d.db"
    assert main(["grid", "run", str(grid), "--db", str(db), "--root", str(tmp_path / "runs")]) == 0
    store = Store(db)
    assert [r["status"] for r in store.denoisers()] == ["done", "done"]
    run_dir = Path(next(r["run_dir"] for r in store.runs() if r["hash"] == plan.train[0].hash))
    fits = {p.name: p.read_bytes() for p in (run_dir / "denoisers").glob("*.pt")}
    assert set(fits) == {f"{kind}[{FIT}].pt" for kind in ("ae", "vae")}  # not the defaults: files of their own
    assert len(store.evaluations()) == 6 * 3  # (SAC, SAC-SA, +aed, +vaed, both +bdr) x (natural, random, min-q)
    assert (run_dir / "evals" / "bdr:0.1:floor" / "min-q-gray-eps0.3-steps3.json").exists()
    refit = tmp_path / "refit.yaml"
    refit.write_text(DENOISED.replace("vaed: {epochs: 2, refresh_every: 1, holdout: 20}", "vaed: {epochs: 1}"))
    assert main(["grid", "run", str(refit), "--db", str(db), "--root", str(tmp_path / "runs")]) == 0
    assert {p.name for p in (run_dir / "denoisers").glob("*.pt")} == {*fits, "vae[epochs=1].pt"}
    assert all((run_dir / "denoisers" / name).read_bytes() == blob for name, blob in fits.items())
    capsys.readouterr()
    assert main(["report", "--db", str(db)]) == 0
    rows = [line.split(" | ")[0] for line in capsys.readouterr().out.split("## Computational cost")[0].splitlines()
            if line.startswith("| SAC")]
    assert rows == ["| SAC (1 seed)", "| SAC [test T: bdr:0.1:floor] (1 seed)", f"| SAC-TIRL-AED[{FIT}] (1 seed)",
                    "| SAC-TIRL-VAED[epochs=1] (1 seed)", f"| SAC-TIRL-VAED[{FIT}] (1 seed)", "| SAC-SA (1 seed)",
                    "| SAC-SA [test T: bdr:0.1:floor] (1 seed)"]


def test_a_setting_written_as_an_integer_is_the_same_run_as_its_float_default(tmp_path):
    plans = []
    for i, none in enumerate(["{}", "{sa_reg: 0}", "[{sa_reg: 0.0}]"]):
        grid = tmp_path / f"g{i}.yaml"
        grid.write_text(f"envs: [InvertedPendulum-v5]\ndefenses: {{none: {none}}}\nseeds: [0]\ntrain: {{steps: 100}}")
        plans.append(expand(grid, tmp_path))
    assert len({p.train[0].hash for p in plans}) == 1


def test_a_later_feature_changes_a_runs_hash_only_when_turned_on(tmp_path):
    hashes = []
    for i, train in enumerate(["{steps: 100}", "{steps: 100, action_range: env}", "{steps: 100, action_range: unit}"]):
        grid = tmp_path / f"g{i}.yaml"
        grid.write_text(f"envs: [InvertedPendulum-v5]\ndefenses: {{none: {{}}}}\nseeds: [0]\ntrain: {train}")
        hashes.append(expand(grid, tmp_path).train[0].hash)
    assert hashes[0] == hashes[1] != hashes[2]
    bad = tmp_path / "bad.yaml"
    bad.write_text("envs: [InvertedPendulum-v5]\ndefenses: {none: {}}\nseeds: [0]\ntrain: {action_range: full}")
    with pytest.raises(UsageError, match="unknown --action-range 'full'; valid: env, unit"):
        expand(bad, tmp_path)


def test_a_denoiser_setting_at_its_default_is_the_plain_denoiser(tmp_path):
    def plan(denoisers: str) -> tuple[list[tuple[str, str]], set[str]]:
        grid = tmp_path / "g.yaml"
        grid.write_text(f"envs: [InvertedPendulum-v5]\ndefenses: {{none: {{}}}}\nseeds: [0]\ndenoisers: {denoisers}\n")
        p = expand(grid, tmp_path)
        labels = {json.loads(j.options).get("defense") for j in p.evaluate}
        return [(j.hash, j.options) for j in p.denoise], labels

    plain = plan("[aed]")
    assert plan("{aed: {clean_fraction: 0.0, epochs: 60, eps: null}}") == plain  # same fit, file and rows
    fits, labels = plan("{aed: {clean_fraction: 0.5, epochs: 60}}")
    assert fits[0][0] != plain[0][0][0] and labels == {None, "aed[clean_fraction=0.5]"}


def ensemble_grid(tmp_path: Path) -> Path:
    """The tiny grid with SAC and VQ at three seeds each, `ensemble: true`: six runs that can train together."""
    grid = tmp_path / "ens.yaml"
    grid.write_text(TINY.read_text().replace("  bdr: {bin_width: 0.05}", "  vq: {codebook_size: 32}")
                    .replace("seeds: [0, 1]", "seeds: [0, 1, 2]") + "ensemble: true\n")
    return grid


@pytest.mark.parametrize("workers, sizes", [(1, [6]), (2, [3, 3]), (4, [2, 1, 2, 1]), (8, [1] * 6)])
def test_ensembles_split_the_partners_into_one_contiguous_share_per_worker(tmp_path, workers, sizes):
    """The six runs' ensembles: `workers` shares in plan order (fixed by the plan, not by timing), each run once."""
    from tirl.experiments.grid import TrainGroup
    from tirl.experiments.scheduler import ensembles, group_of

    plan = expand(ensemble_grid(tmp_path), tmp_path / "runs")
    ensemble = ensembles(plan.train, workers)
    todo = {j.hash: j for j in plan.train}
    groups = []
    while todo:
        first = next(iter(todo.values()))
        group = group_of(first, todo, ensemble)
        groups.append(group.members if isinstance(group, TrainGroup) else (group,))
        assert groups[-1][0] is first
    assert [len(g) for g in groups] == sizes
    assert [j for g in groups for j in g] == plan.train  # contiguous shares, every run once


def test_ensemble_grid_trains_its_runs_as_one_ensemble_per_worker(tmp_path, capsys):
    grid = ensemble_grid(tmp_path)
    db = tmp_path / "e.db"
    assert main(["grid", "run", str(grid), "--db", str(db), "--root", str(tmp_path / "runs"), "--workers", "2"]) == 0
    log = capsys.readouterr().err
    groups = re.findall(r"^(train .*): done \((\d) runs as one ensemble", log, re.M)
    assert [n for _, n in groups] == ["3", "3"]  # the six runs spread over both workers, SAC and VQ together
    assert any("none" in label and "vq codebook_size=32" in label for label, _ in groups)
    runs = Store(db).runs()
    assert len(runs) == 6 and {(r["status"], r["steps"]) for r in runs} == {("done", 200)}
    assert len(Store(db).evaluations()) == 6 * 3
    assert main(["grid", "run", str(grid), "--db", str(db), "--root", str(tmp_path / "runs")]) == 0
    assert "0 run, 24 already done" in capsys.readouterr().out


def test_certification_jobs_store_the_certificate_of_each_bdr_run(tmp_path, capsys):
    from tirl.certificates import certify_run
    from tirl.train import EVAL_SEED

    grid = tmp_path / "certified.yaml"
    grid.write_text(TINY.read_text().replace("seeds: [0, 1]", "seeds: [0]").replace("[random, action-diff]", "[random]")
                    + "certify: {episodes: 2, max_steps: 40}\n")
    plan = expand(grid, tmp_path / "runs")
    assert [(j.eps, j.episodes) for j in plan.certify] == [(0.3, 2)]  # the BDR run only: SAC has no certificate
    db = tmp_path / "c.db"
    assert main(["grid", "run", str(grid), "--db", str(db), "--root", str(tmp_path / "runs")]) == 0
    (row,) = Store(db).certificates()
    run_dir = Path(next(r["run_dir"] for r in Store(db).runs() if r["defense"] == "bdr"))
    direct = certify_run(run_dir, 0.3, 2, EVAL_SEED, 40)
    assert row["status"] == "done" and row["steps"] == direct["steps"] > 0
    assert row["certified"] == direct["certified"] and json.loads(row["radius"]) == direct["radius"]
    capsys.readouterr()
    assert main(["report", "--db", str(db)]) == 0
    section = capsys.readouterr().out.split("## Certified steps")[1]
    assert "| SAC-TIRL-BDR (1 seed) |" in section and "| SAC (" not in section
    assert f"| SAC-TIRL-BDR (1 seed) | {direct['certified']:.3f} |" in section  # one seed: no std


@pytest.mark.parametrize("certify, named", [("certify: {episodes: 0}", "certify.episodes must be >= 1"),
                                            ("certify: {eps: 0.1}", "certify"), ("certify: 3", "certify must be")])
def test_bad_certify_entry_is_exit_2(tmp_path, capsys, certify, named):
    grid = tmp_path / "bad.yaml"
    grid.write_text(TINY.read_text() + certify + "\n")
    assert main(["grid", "run", str(grid), "--db", str(tmp_path / "b.db"), "--root", str(tmp_path / "runs")]) == 2
    assert named in capsys.readouterr().err and not (tmp_path / "b.db").exists()


RUNS = ("envs: [InvertedPendulum-v5]\ntrain: {steps: 300, warmup_steps: 100}\n"
        "evaluate: {attacks: [random], episodes: 2}\n")


def write(tmp: Path, name: str, text: str) -> Path:
    (tmp / name).write_text(text)
    return tmp / name


def test_blocks_take_the_files_keys_as_defaults_sections_merging_key_by_key(tmp_path):
    blocks = write(tmp_path, "blocks.yaml", RUNS + "defenses: {none: {}}\nseeds: [0]\nblocks:\n"
                   "  plain: {}\n  more: {defenses: {bdr: {}}, seeds: [1], evaluate: {threats: [white]}}\n")
    plain = write(tmp_path, "plain.yaml", RUNS + "defenses: {none: {}}\nseeds: [0]\n")
    more = write(tmp_path, "more.yaml", RUNS.replace("episodes: 2}", "episodes: 2, threats: [white]}")
                 + "defenses: {bdr: {}}\nseeds: [1]\n")  # defenses and seeds replace; evaluate merges
    whole = expand(blocks, tmp_path)
    assert whole.name == "blocks"
    assert hashes(expand(blocks, tmp_path, only=["plain"])) == hashes(expand(plain, tmp_path))
    assert hashes(expand(blocks, tmp_path, only=["more"])) == hashes(expand(more, tmp_path))
    assert {k: len(v) for k, v in hashes(whole).items()} == {"train": 2, "denoise": 0, "evaluate": 4, "certify": 0}


def test_seeds_and_set_override_every_block_as_if_written_in_the_file(tmp_path):
    grid = write(tmp_path, "g.yaml", RUNS + "defenses: {none: {}}\nblocks:\n  a: {seeds: [0]}\n"
                 "  b: {seeds: [1], defenses: {bdr: {}}, train: {steps: 400}}\n")
    written = write(tmp_path, "w.yaml", RUNS.replace("steps: 300", "steps: 300, norm_freeze: never")
                    .replace("episodes: 2", "episodes: 3") + "defenses: {none: {}}\nseeds: [4, 5]\nblocks:\n  a: {}\n"
                    "  b: {defenses: {bdr: {}}, train: {steps: 400, norm_freeze: never}}\n")
    sets = [parse_set("train.norm_freeze=never"), parse_set("evaluate.episodes=3")]
    plan = expand(grid, tmp_path, seeds=parse_seeds("4-5"), sets=sets)
    assert hashes(plan) == hashes(expand(written, tmp_path))
    assert sorted((j.config["defense"], j.config["seed"], j.config["steps"]) for j in plan.train) == [
        ("bdr", 4, 400), ("bdr", 5, 400), ("none", 4, 300), ("none", 5, 300)]
    assert parse_seeds("1,3,5") == [1, 3, 5] and parse_seeds("1-3,7") == [1, 2, 3, 7]
    assert parse_set("defenses.bdr.bin_width=[0.1, 0.2]") == (("defenses", "bdr", "bin_width"), [0.1, 0.2])


def test_include_runs_the_union_with_the_including_files_keys_over_theirs(tmp_path):
    (tmp_path / "sub").mkdir()
    write(tmp_path / "sub", "a.yaml", RUNS + "defenses: {none: {}}\nseeds: [0]\n")
    write(tmp_path / "sub", "b.yaml",
          RUNS + "name: bee\ndefenses: {bdr: {}}\nblocks:\n  x: {seeds: [0]}\n  y: {seeds: [1]}\n")
    top = write(tmp_path, "top.yaml", "name: top\ninclude: [sub/a.yaml, sub/b.yaml]\nevaluate: {episodes: 3}\n")
    plan = expand(top, tmp_path / "runs")
    episodes = [parse_set("evaluate.episodes=3")]
    union = [hashes(expand(tmp_path / "sub" / f, tmp_path, sets=episodes)) for f in ("a.yaml", "b.yaml")]
    assert hashes(plan) == {k: union[0][k] | union[1][k] for k in union[0]}
    assert plan.name == "top" and {e.episodes for e in plan.evaluate} == {3}
    assert {Path(j.run_dir).parent.name for j in plan.train} == {"a", "bee"}  # each block keeps its own name
    assert hashes(expand(top, tmp_path, only=["b/y"])) == hashes(expand(tmp_path / "sub" / "b.yaml", tmp_path,
                                                                        sets=episodes, only=["y"]))


def test_a_cell_listed_twice_or_in_two_blocks_is_one_job(tmp_path):
    once = write(tmp_path, "once.yaml", RUNS + "defenses: {bdr: {bin_width: 0.05}}\nseeds: [0]\n")
    twice = write(tmp_path, "twice.yaml", RUNS + "defenses: {bdr: [{bin_width: 0.05}, {bin_width: [0.05, 0.05]}]}\n"
                  "seeds: [0, 0]\nblocks:\n  a: {}\n  b: {ensemble: true}\n")
    plan = expand(twice, tmp_path)
    assert {k: len(v) for k, v in hashes(plan).items()} == {"train": 1, "denoise": 0, "evaluate": 2, "certify": 0}
    assert len(plan.jobs) == 3 and hashes(plan) == hashes(expand(once, tmp_path))
    assert plan.train[0].ensemble  # batched with its seeds since one of its listings asks for it


def test_gray_box_cells_are_planned_only_for_attacks_whose_threats_include_gray(tmp_path, monkeypatch):
    from tirl.attacks import attack_class

    monkeypatch.setattr(attack_class("random"), "threats", ("white",), raising=False)
    grid = write(tmp_path, "g.yaml", RUNS + "defenses: {none: {}}\nseeds: [0]\n")
    cells = {j.attack: j.cells for j in expand(grid, tmp_path, sets=[parse_set("evaluate.threats=[gray, white]"),
                                                                      parse_set("evaluate.eps=[0.1]")]).evaluate}
    assert cells == {"natural": (("none", 0.0),), "random": (("white", 0.1),)}
    gray_only = expand(grid, tmp_path, sets=[parse_set("evaluate.threats=[gray]")])
    assert [j.attack for j in gray_only.evaluate] == ["natural"]


def test_the_adaptive_attacks_get_no_gray_box_cell(tmp_path):
    grid = write(tmp_path, "g.yaml", RUNS.replace("[random]", "[random, codeword, bin-flip, random-search], "
                                                  "threats: [gray, white]")
                 + "defenses: {bdr: {}, vq: {codebook_size: 50}}\nseeds: [0]\n")
    threats = {(j.attack, t) for j in expand(grid, tmp_path).evaluate for t, _ in j.cells}
    assert threats == {("natural", "none"), ("random", "gray"), ("random", "white"), ("codeword", "white"),
                       ("bin-flip", "white"), ("random-search", "white")}


BAD_OVERRIDES = [
    (["--seeds", "x"], "--seeds takes seeds like 4-5"),
    (["--seeds", "5-3"], "--seeds takes seeds like 4-5"),
    (["--set", "train.steps"], "--set takes KEY.PATH=VALUE"),
    (["--set", "trian.steps=5"], "unknown key 'trian'; valid: name, envs"),
    (["--set", "train.stepz=5"], "unknown key 'stepz' in train; valid: bin_width"),
    (["--set", "evaluate.eps=[0.1"], "is not a YAML value"),
    (["--set", "seeds=[]"], "seeds must be a int or a non-empty list"),
    (["--block", "nope"], "has no block 'nope'; its blocks: tiny"),
]


@pytest.mark.parametrize("extra, named", BAD_OVERRIDES)
def test_bad_override_is_one_line_exit_2_before_anything_is_written(tmp_path, capsys, extra, named):
    assert main(["grid", "run", str(TINY), "--db", str(tmp_path / "t.db"), *extra]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("tirl: error: ") and named in err, err
    assert not (tmp_path / "t.db").exists()


@pytest.mark.parametrize("files, named", [
    ({"top.yaml": "include: [top.yaml]\n"}, "include cycle"),
    ({"top.yaml": "include: [a.yaml]\n", "a.yaml": "include: [top.yaml]\n"}, "include cycle"),
    ({"top.yaml": "include: [gone.yaml]\n"}, "no grid file"),
    ({"top.yaml": "include: [a/g.yaml, b/g.yaml]\n", "a/g.yaml": "blocks: {x: {}}\n", "b/g.yaml": "blocks: {x: {}}\n"},
     "two blocks named 'g/x'"),
    ({"top.yaml": "blocks: [a, b]\n"}, "blocks must be a non-empty mapping"),
    ({"top.yaml": RUNS + "defenses: {none: {}}\nseeds: [0]\nblocks: {a: {include: [x.yaml]}}\n"}, "'include'"),
])
def test_bad_composition_is_one_line_exit_2(tmp_path, capsys, files, named):
    for name, text in files.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text(text)
    assert main(["grid", "status", str(tmp_path / "top.yaml"), "--db", str(tmp_path / "t.db")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and named in err, err


GOLDEN = json.loads((ROOT / "tests" / "golden" / "grid_hashes.json").read_text())["grids"]  # the 43 files replaced
ROW = re.compile(r"^#\s+(\S+\.yaml)\s+(tirl grid run \S+.*)$")  # a header's "old file   command" row
KINDS = ("train", "denoise", "evaluate", "certify")


NEW_GRIDS = {GRIDS / "paper" / "budget.yaml"}  # grids added after the 43 old files were consolidated


def committed_grids() -> list[Path]:
    return sorted(GRIDS.rglob("*.yaml"))


def consolidated_grids() -> list[Path]:
    """The committed grids that replaced the 43 old files (each old file's jobs live in exactly these)."""
    return [p for p in committed_grids() if p not in NEW_GRIDS]


def reproductions() -> dict[str, str]:
    """Old grid file -> the command its replacement's header gives for it (a file kept as it was: itself)."""
    rows = {"tiny.yaml": "tirl grid run grids/tiny.yaml"}
    for path in committed_grids():
        for old, command in (ROW.match(line).groups() for line in path.read_text().splitlines() if ROW.match(line)):
            assert old not in rows, f"{old} reproduced twice"
            rows[old] = command
    return rows


def planned(command: str, tmp: Path):
    """The plan `tirl grid run ...` would run, expanded as the command line does."""
    args = build_parser().parse_args([*shlex.split(command)[1:], "--root", str(tmp)])
    return plan_of(args)


def test_grids_holds_a_handful_of_files_each_parsing_whole_and_block_by_block(tmp_path):
    assert [p for p in sorted(GRIDS.rglob("*")) if p.is_file()] == committed_grids() and len(committed_grids()) <= 12
    for path in committed_grids():
        whole = hashes(expand(path, tmp_path))
        blocks = [hashes(expand(path, tmp_path, only=[name])) for name in grid_blocks(path)]
        assert whole["train"] and whole == {k: set().union(*(b[k] for b in blocks)) for k in KINDS}, path


@pytest.mark.parametrize("old", sorted(GOLDEN))
def test_the_command_for_an_old_grid_plans_exactly_its_jobs(tmp_path, old):
    plan = planned(reproductions()[old], tmp_path)
    assert {k: sorted(v) for k, v in hashes(plan).items()} == GOLDEN[old]


def test_the_committed_grids_plan_exactly_the_old_grids_jobs(tmp_path):
    assert set(reproductions()) == set(GOLDEN)
    assert not any(ROW.match(line) for path in NEW_GRIDS for line in path.read_text().splitlines())
    new = [hashes(expand(path, tmp_path)) for path in consolidated_grids()]
    for kind in KINDS:
        assert set().union(*(n[kind] for n in new)) == {h for old in GOLDEN.values() for h in old[kind]}, kind
    everything = hashes(expand(GRIDS / "results" / "all.yaml", tmp_path))  # RESULTS.md in one command
    assert everything == {k: {h for name, old in GOLDEN.items() if name.startswith("results-") for h in old[k]}
                          for k in KINDS}


def test_every_job_in_the_results_database_is_still_planned(tmp_path):
    db = sqlite3.connect(f"file:{ROOT / 'results' / 'tirl.db'}?mode=ro", uri=True)
    plans = [hashes(expand(path, tmp_path)) for path in (GRIDS / "results" / "all.yaml", *sorted(NEW_GRIDS))]
    plan = {kind: set().union(*(p[kind] for p in plans)) for kind in KINDS}
    for kind, table in zip(KINDS, ("runs", "denoisers", "eval_jobs", "certificates")):
        stored = {h for (h,) in db.execute(f"SELECT hash FROM {table}")}
        assert stored and stored <= plan[kind], (table, sorted(stored - plan[kind])[:5])
    adaptive = db.execute("SELECT COUNT(*) FROM evaluations WHERE threat = 'gray' AND attack IN "
                          "('codeword', 'bin-flip', 'random-search')").fetchone()[0]
    assert adaptive == 0  # no gray-box adaptive cell was ever stored, so none is dropped from the report


BUDGET = GRIDS / "paper" / "budget.yaml"


def test_the_paper_budget_grid_reuses_the_official_frame_runs_and_adds_full_budget_attacks(tmp_path):
    budget = expand(BUDGET, tmp_path, seeds=[4, 5], only=["inverted-pendulum"])
    results = expand(IP, tmp_path, seeds=[4, 5], only=["official-stats-seeds"])
    assert {j.hash for j in results.train} <= {j.hash for j in budget.train}
    learned = [e for e in budget.evaluate if e.attack in ("robust-sarsa", "pa-ad")]
    assert learned and all(json.loads(e.options).get("budget", 1.0) == 1.0 for e in learned)
    assert all(t == "white" for e in budget.evaluate if e.attack == "worst-of" for t, _ in e.cells)


SMOOTHED = TINY.read_text().replace("seeds: [0, 1]", "seeds: [0]").replace("[random, action-diff]", "[random]")


@pytest.mark.parametrize("certify, named", [
    ("certify: {smoothing: 0}", "certify.smoothing must be finite sigmas > 0"),
    ("certify: {smoothing: [0.2, -1]}", "certify.smoothing must be finite sigmas > 0"),
    ("certify: {smoothing: .inf}", "certify.smoothing must be finite sigmas > 0"),
    ("certify: {smoothing: []}", "certify.smoothing must be a int or float"),
    ("certify: {smoothing: wide}", "certify.smoothing must be a int or float"),
    ("certify: {alpha: 0.1}", "give certify.smoothing too"),
    ("certify: {smoothing: 0.2, alpha: 1}", "certify.alpha must be a number in (0, 1)"),
    ("certify: {smoothing: 0.2, alpha: [0.05]}", "certify.alpha must be a number in (0, 1)")])
def test_bad_smoothing_in_a_certify_entry_is_one_line_exit_2(tmp_path, capsys, certify, named):
    grid = tmp_path / "bad.yaml"
    grid.write_text(SMOOTHED + certify + "\n")
    assert main(["grid", "run", str(grid), "--db", str(tmp_path / "b.db"), "--root", str(tmp_path / "runs")]) == 2
    err = capsys.readouterr().err.strip()
    assert named in err and len(err.splitlines()) == 1 and not (tmp_path / "b.db").exists()


@pytest.mark.parametrize("smoothing, sigmas, alpha", [
    ("0.2", [0.2], 0.05), ("[0.2, 0.5, 0.2]", [0.2, 0.5], 0.05), ("1", [1.0], 0.05),
    ("0.2, alpha: 0.05", [0.2], 0.05), ("0.2, alpha: 0.01", [0.2], 0.01)])
def test_smoothing_adds_one_job_per_run_sigma_and_eps_keeping_the_exact_jobs(tmp_path, smoothing, sigmas, alpha):
    exact = tmp_path / "exact.yaml"
    exact.write_text(SMOOTHED.replace("eps: [0.3]", "eps: [0.0, 0.3, 0.003]") + "certify: {episodes: 2}\n")
    smoothed = tmp_path / "smoothed.yaml"
    smoothed.write_text(exact.read_text().replace("certify: {episodes: 2}",
                                                  f"certify: {{episodes: 2, smoothing: {smoothing}}}"))
    before, after = expand(exact, tmp_path / "runs"), expand(smoothed, tmp_path / "runs")
    assert {k: v for k, v in hashes(after).items() if k != "certify"} == {k: v for k, v in hashes(before).items()
                                                                           if k != "certify"}
    assert [j for j in after.certify if j.sigma is None] == before.certify  # the exact jobs, hashes unchanged
    added = [(j.run, j.sigma, j.alpha, j.eps) for j in after.certify if j.sigma is not None]
    assert added == [(run.hash, sigma, alpha, eps) for run in after.train for sigma in sigmas for eps in (0.3, 0.003)]
    assert len({j.hash for j in after.certify}) == len(after.certify)
    default = tmp_path / "default.yaml"
    default.write_text(exact.read_text().replace("certify: {episodes: 2}",
                                                 f"certify: {{episodes: 2, smoothing: {sigmas[0]}}}"))
    same = {j.hash for j in expand(default, tmp_path / "runs").certify} <= {j.hash for j in after.certify}
    assert same == (alpha == 0.05)  # an alpha at its default is the default's job; another is a job of its own


def test_a_smoothed_certificate_job_stores_its_row_and_the_report_shows_it_and_a_rerun_is_a_no_op(tmp_path, capsys):
    from tirl.smoothing import certify_smoothed
    from tirl.train import EVAL_SEED

    grid = tmp_path / "smoothed.yaml"
    grid.write_text(SMOOTHED.replace("defenses:\n  none: {}\n  bdr: {bin_width: 0.05}\n", "defenses:\n  none: {}\n")
                    .replace("eps: [0.3]", "eps: [0.003]") + "certify: {episodes: 3, max_steps: 40, smoothing: 0.2}\n")
    db, run = tmp_path / "s.db", ["--db", str(tmp_path / "s.db"), "--root", str(tmp_path / "runs")]
    assert main(["grid", "run", str(grid), *run]) == 0
    (row,) = Store(db).certificates()
    direct = certify_smoothed(Path(Store(db).runs()[0]["run_dir"]), 0.2, 0.05, 0.003, 3, EVAL_SEED, 40)
    assert (row["status"], row["sigma"], row["alpha"], row["eps"], row["episodes"]) == ("done", 0.2, 0.05, 0.003, 3)
    assert (row["mean"], row["certified_return"], row["floor_known"]) == (
        direct["mean"], direct["certified_return"], 1)
    assert 0 < row["certified_return"] < row["mean"]  # at eps 0.003 the bound is neither vacuous nor the mean
    capsys.readouterr()
    assert main(["report", "--db", str(db)]) == 0
    section = capsys.readouterr().out.split("## Certified steps and returns")[1]
    header, line = [[c.strip() for c in text.strip("|").split("|")]
                    for text in section.splitlines() if text.startswith("| ") and "---" not in text]
    assert header == ["Method", "Smoothed clean return (sigma 0.2, 3 episodes)",
                      "Certified return (sigma 0.2, 95%, eps 0.003, 3 episodes)"]
    assert line == ["SAC (1 seed)", f"{direct['mean']:.2f}", f"{direct['certified_return']:.2f}"]
    updated = [r["updated"] for r in Store(db).certificates()]
    assert main(["grid", "run", str(grid), *run]) == 0
    assert "4 jobs: 0 run, 4 already done, 0 failed" in capsys.readouterr().out
    assert [r["updated"] for r in Store(db).certificates()] == updated
