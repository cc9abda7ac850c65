"""The results database: idempotent upserts, claims, concurrent writers, unusable files, the migration of a
database made before a column was added."""

from __future__ import annotations

import json
import os
import shutil
import socket
import sqlite3
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from tirl.cli import main
from tirl.errors import UsageError
from tirl.experiments.store import ADDED_COLUMNS, BUSY, CLAIMED, DONE, Store

ROOT = Path(__file__).resolve().parents[1]

RUN = {"hash": "r1", "env": "InvertedPendulum-v5", "defense": "none", "params": "{}", "seed": 0,
       "config": "{}", "run_dir": "/nonexistent"}


def cell(attack: str, eps: float, mean: float) -> dict:
    return {"run": "r1", "attack": attack, "eps": eps, "threat": "gray", "episodes": 2, "options": "{}",
            "returns": [mean, mean], "lengths": [5, 5], "mean": mean, "action_diff": 0.1, "unchanged": 0.5,
            "wall_s": 1.0, "prepare_s": 0.0, "revision": 0}


def test_upsert_is_idempotent_and_updates(tmp_path):
    store = Store(tmp_path / "t.db")
    store.register_run(RUN)
    store.upsert_evaluation(cell("random", 0.3, 10.0))
    store.upsert_evaluation(cell("random", 0.3, 12.0))
    store.upsert_evaluation(cell("random", 0.5, 7.0))
    rows = store.evaluations()
    assert [(r["eps"], r["mean"], r["returns"]) for r in rows] == [(0.3, 12.0, [12.0, 12.0]), (0.5, 7.0, [7.0, 7.0])]
    assert store.register_run({**RUN, "run_dir": "/elsewhere"}) == "/nonexistent"  # known run keeps its dir


def test_claims_dead_owner_taken_over_live_owner_busy(tmp_path):
    store = Store(tmp_path / "t.db")
    store.register_run(RUN)
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    host = socket.gethostname()
    assert store.claim("runs", "r1", f"{host}:{dead.pid}") == CLAIMED
    assert store.claim("runs", "r1", f"{host}:{os.getpid()}") == CLAIMED  # the dead owner's claim is taken over
    live = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        assert store.claim("runs", "r1", f"{host}:{live.pid}") == CLAIMED
        assert store.claim("runs", "r1", f"{host}:{os.getpid()}") == BUSY
    finally:
        live.kill()
        live.wait()
    assert store.claim("runs", "r1", f"{host}:{os.getpid()}") == CLAIMED
    store.finish("runs", "r1", f"{host}:{os.getpid()}", steps=5)
    assert store.claim("runs", "r1", f"{host}:{os.getpid()}") == DONE
    assert store.runs()[0]["steps"] == 5


WRITER = textwrap.dedent("""
    import sys, time
    from pathlib import Path
    from tirl.experiments.store import Store
    db, name, barrier, writers, each = sys.argv[1], sys.argv[2], Path(sys.argv[3]), int(sys.argv[4]), int(sys.argv[5])
    store = Store(db)
    claimed = store.claim("runs", "r1", "elsewhere:" + name)
    (barrier / name).touch()  # ready; then wait for every writer (however slowly the others started)
    deadline = time.monotonic() + 600
    while len(list(barrier.iterdir())) < writers:
        if time.monotonic() > deadline:
            sys.exit("the other writers never became ready")
        time.sleep(0.01)
    began = time.time()
    for i in range(each):
        row = dict(run="r1", attack=name if i % 2 else "shared", eps=float(i), threat="gray", episodes=2,
                   options="{}", returns=[float(i)], lengths=[1], mean=float(i), action_diff=0.0,
                   unchanged=1.0, wall_s=0.0, prepare_s=0.0, revision=0)
        store.upsert_evaluation(row)
    print(claimed, began, time.time())
""")


def test_four_workers_writing_2000_evaluations_lose_nothing_and_duplicate_nothing(tmp_path):
    db, names, each, barrier = tmp_path / "t.db", ("a", "b", "c", "d"), 1000, tmp_path / "ready"
    Store(db).register_run(RUN)
    barrier.mkdir()
    procs = [subprocess.Popen([sys.executable, "-c", WRITER, str(db), name, str(barrier), str(len(names)), str(each)],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for name in names]
    outs = [p.communicate(timeout=900) for p in procs]
    assert [p.returncode for p in procs] == [0] * 4, [o[1][-500:] for o in outs]
    claims, began, ended = zip(*(o[0].split() for o in outs))
    assert sorted(claims) == ["busy"] * 3 + ["claimed"]  # one job, one owner
    assert max(map(float, began)) < min(map(float, ended))  # the four writers were writing at the same time
    rows = Store(db).evaluations()
    keys = [(r["attack"], r["eps"]) for r in rows]
    assert len(keys) == len(set(keys)) == 4 * each // 2 + each // 2  # each worker's odd cells, the shared even once
    for name in names:
        assert {(r["attack"], r["eps"]) for r in rows if r["attack"] == name} == {
            (name, float(i)) for i in range(1, each, 2)}


@pytest.mark.parametrize("kind", ["garbage", "directory"])
def test_unusable_database_is_one_line_exit_2(tmp_path, capsys, kind):
    db = tmp_path / "bad.db"
    if kind == "garbage":
        db.write_bytes(b"this is not an sqlite database, just some text" * 100)
    else:
        db.mkdir()
    with pytest.raises(UsageError):
        Store(db)
    assert main(["report", "--db", str(db)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("tirl: error: ") and "bad.db" in err and len(err.splitlines()) == 1


def certificate_columns(path) -> list[str]:
    db = sqlite3.connect(path)
    try:
        return [row[1] for row in db.execute("PRAGMA table_info(certificates)")]
    finally:
        db.close()


def schema_version(path) -> int:
    db = sqlite3.connect(path)
    try:
        return db.execute("PRAGMA schema_version").fetchone()[0]
    finally:
        db.close()


def database_before_smoothing(tmp_path) -> Path:
    """A database as the store made it before the smoothed certificate's columns, with one exact certificate."""
    path = tmp_path / "old.db"
    store = Store(path)
    store.register_run(RUN)
    store.register_certificate("c1", "r1", 0.3, 10)
    store.claim("certificates", "c1", "fixture:1")
    store.finish("certificates", "c1", "fixture:1", steps=400, certified=0.75, radius='{"mean": 0.1}')
    db = sqlite3.connect(path)
    for column in ADDED_COLUMNS["certificates"]:
        db.execute(f"ALTER TABLE certificates DROP COLUMN {column.split()[0]}")
    db.close()
    return path


def committed_database_copy(tmp_path) -> Path:
    """A copy of the committed results database (never the file itself) as it was before the smoothed
    certificate's columns: its real rows, the columns a store has since added dropped again."""
    path = tmp_path / "tirl.db"
    shutil.copyfile(ROOT / "results" / "tirl.db", path)
    db = sqlite3.connect(path)
    present = set(certificate_columns(path))
    for column in ADDED_COLUMNS["certificates"]:
        if column.split()[0] in present:
            db.execute(f"ALTER TABLE certificates DROP COLUMN {column.split()[0]}")
    db.commit()
    db.close()
    return path


@pytest.mark.parametrize("make", [database_before_smoothing, committed_database_copy])
def test_a_database_from_before_the_smoothed_certificate_opens_migrated_its_rows_unchanged(tmp_path, make):
    path = make(tmp_path)
    db = sqlite3.connect(path)
    before = [tuple(row) for row in db.execute("SELECT hash, run, eps, episodes, status, certified, radius "
                                               "FROM certificates ORDER BY hash")]
    db.close()
    added = [column.split()[0] for column in ADDED_COLUMNS["certificates"]]
    assert before and not set(added) & set(certificate_columns(path))
    rows = Store(path).certificates()
    assert certificate_columns(path)[-len(added):] == added
    assert [(r["hash"], r["run"], r["eps"], r["episodes"], r["status"], r["certified"], r["radius"])
            for r in rows] == before
    assert all(r[column] is None for r in rows for column in added)  # every old row is an exact certificate
    version = schema_version(path)
    Store(path)
    assert schema_version(path) == version  # a migrated database opens without another write to its schema


def test_a_database_from_before_attack_revisions_reads_none_and_keeps_its_cells(tmp_path):
    path = tmp_path / "old.db"
    store = Store(path)
    store.register_run(RUN)
    store.upsert_evaluation(cell("robust-sarsa", 0.3, 10.0))
    db = sqlite3.connect(path)
    db.execute("ALTER TABLE evaluations DROP COLUMN revision")
    db.commit()
    db.close()
    store = Store(path)  # migrated on open: the old cell reads revision None (before revisions were recorded)
    store.upsert_evaluation({**cell("robust-sarsa", 0.5, 7.0), "revision": 1})
    assert [(r["eps"], r["mean"], r["revision"]) for r in store.evaluations()] == [(0.3, 10.0, None), (0.5, 7.0, 1)]


def test_a_database_from_before_training_curves_reads_none_and_keeps_its_runs(tmp_path):
    path = tmp_path / "old.db"
    store = Store(path)
    store.register_run(RUN)
    store.claim("runs", "r1", "fixture:1")
    store.finish("runs", "r1", "fixture:1", steps=400)
    db = sqlite3.connect(path)
    db.execute("ALTER TABLE runs DROP COLUMN curve")
    db.commit()
    db.close()
    store = Store(path)  # migrated on open: the old run has no curve until one is recorded
    assert [(r["hash"], r["status"], r["steps"], r["curve"]) for r in store.runs()] == [("r1", "done", 400, None)]
    store.record_curve("r1", [[200, 10.0], [400, 12.5]])
    assert json.loads(store.runs()[0]["curve"]) == [[200, 10.0], [400, 12.5]]


@pytest.mark.parametrize("sigma, alpha", [(None, None), (0.2, 0.05), (0.5, 0.01)])
def test_a_certificate_row_keeps_its_smoothing_and_result(tmp_path, sigma, alpha):
    store = Store(tmp_path / "t.db")
    store.register_run(RUN)
    store.register_certificate("c1", "r1", 0.3, 10, sigma, alpha)
    store.register_certificate("c1", "r1", 0.3, 10)  # a known job keeps its row
    assert store.claim("certificates", "c1", "fixture:1") == CLAIMED
    store.finish("certificates", "c1", "fixture:1", mean=900.0, certified_return=412.5, floor_known=1)
    (row,) = store.certificates()
    assert (row["sigma"], row["alpha"], row["status"]) == (sigma, alpha, "done")
    assert (row["mean"], row["certified_return"], row["floor_known"], row["certified"]) == (900.0, 412.5, 1, None)


def test_a_heartbeat_the_database_refuses_once_is_skipped_and_the_beats_go_on(tmp_path, monkeypatch):
    from tirl.errors import UsageError
    from tirl.experiments import jobs

    store = Store(tmp_path / "t.db")
    store.register_run(RUN)
    assert store.claim("runs", "r1", "fixture:1") == CLAIMED
    calls = []

    def flaky(table: str, hash_: str, owner: str) -> None:
        calls.append(time.monotonic())
        if len(calls) == 1:
            raise UsageError("cannot use results database (database disk image is malformed)")

    monkeypatch.setattr(jobs, "HEARTBEAT_S", 0.01)
    monkeypatch.setattr(store, "heartbeat", flaky)
    with jobs.Heartbeat(store, "runs", "r1", "fixture:1") as beats:
        deadline = time.monotonic() + 60
        while len(calls) < 3 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert beats.thread.is_alive()
    assert len(calls) >= 3  # the refused first beat did not stop the thread
