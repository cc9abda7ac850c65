"""The results database: idempotent upserts, claims, concurrent writers, unusable files."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import textwrap

import pytest

from tirl.cli import main
from tirl.errors import UsageError
from tirl.experiments.store import BUSY, CLAIMED, DONE, Store

RUN = {"hash": "r1", "env": "InvertedPendulum-v5", "defense": "none", "params": "{}", "seed": 0,
       "config": "{}", "run_dir": "/nonexistent"}


def cell(attack: str, eps: float, mean: float) -> dict:
    return {"run": "r1", "attack": attack, "eps": eps, "threat": "gray", "episodes": 2, "options": "{}",
            "returns": [mean, mean], "lengths": [5, 5], "mean": mean, "action_diff": 0.1, "unchanged": 0.5,
            "wall_s": 1.0, "prepare_s": 0.0}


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
                   unchanged=1.0, wall_s=0.0, prepare_s=0.0)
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
