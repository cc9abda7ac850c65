"""The results database: one SQLite file (WAL mode) shared by every worker of a grid.

Tables:
  runs         one training job per config hash: env, defense, params, seed, status, checkpoint, speed
  denoisers    one denoiser-training job per (run, kind): TIRL-AED / TIRL-VAED fitted to a run's replay buffer
  eval_jobs    one evaluation job per (run, attack, settings): its status, for claims and `grid status`
  certificates one certification job per (run, eps, episodes[, sigma, alpha]): BDR/VQ certified-step fraction
               and radii, or (sigma set) the Gaussian-smoothed policy's clean mean and certified return
  evaluations  one row per (run, attack, eps, threat, episodes, options): per-episode returns and diagnostics,
               and the revision of the attack's definition it ran at (tirl.revisions)
  superseded_evaluations  every evaluation row a rerun at a later revision replaced, as it was, and when;
               reason 'retrained' for every cell of a run's agent since trained again (its directory was gone)
Every write is one `BEGIN IMMEDIATE` transaction on a fresh connection, so several processes (local
workers, Ray tasks on this host) may write at once; writers queue on the lock for up to BUSY_MS.
Rows are upserted by their unique keys, so re-running a job never duplicates a result. A database made
before a column was added gets it on first open (ADDED_COLUMNS), its rows reading NULL there.

A job is claimed by writing its owner (host:pid) and a heartbeat; a claim whose process is gone
(same host) or whose heartbeat is older than STALE_S (any host) is taken over, which is how a cell
killed half-way gets redone.
"""

from __future__ import annotations

import json
import os
import socket
import sqlite3
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator

from tirl.errors import UsageError

BUSY_MS = 60_000
STALE_S = 120.0
STATUSES = ("pending", "running", "done", "failed")
JOB_TABLES = ("runs", "denoisers", "eval_jobs", "certificates")
CLAIMED, DONE, BUSY, FAILED = "claimed", "done", "busy", "failed"
EVAL_KEY = ("run", "attack", "eps", "threat", "episodes", "options")
EVAL_FIELDS = EVAL_KEY + ("returns", "lengths", "mean", "action_diff", "unchanged", "wall_s", "prepare_s", "revision")

EVALUATION_COLUMNS = """id INTEGER PRIMARY KEY,
  run TEXT NOT NULL REFERENCES runs(hash),
  attack TEXT NOT NULL,
  eps REAL NOT NULL,
  threat TEXT NOT NULL,
  episodes INTEGER NOT NULL,
  options TEXT NOT NULL,
  returns TEXT NOT NULL,
  lengths TEXT NOT NULL,
  mean REAL NOT NULL,
  action_diff REAL,
  unchanged REAL,
  wall_s REAL,
  prepare_s REAL,
  updated REAL,
  revision INTEGER"""  # an evaluation row; superseded_evaluations keeps replaced ones in the same columns
SCHEMA = f"""
CREATE TABLE IF NOT EXISTS runs (
  hash TEXT PRIMARY KEY,
  env TEXT NOT NULL,
  defense TEXT NOT NULL,
  params TEXT NOT NULL,
  seed INTEGER NOT NULL,
  config TEXT NOT NULL,
  run_dir TEXT NOT NULL,
  status TEXT NOT NULL DEFAULT 'pending' CHECK (status IN ('pending', 'running', 'done', 'failed')),
  error TEXT,
  owner TEXT,
  heartbeat REAL,
  checkpoint TEXT,
  steps INTEGER,
  wall_s REAL,
  steps_per_s REAL,
  updated REAL,
  curve TEXT
);
CREATE TABLE IF NOT EXISTS denoisers (
  hash TEXT PRIMARY KEY,
  run TEXT NOT NULL REFERENCES runs(hash),
  kind TEXT NOT NULL,
  status TEXT NOT NULL DEFAULT 'pending' CHECK (status IN ('pending', 'running', 'done', 'failed')),
  error TEXT,
  owner TEXT,
  heartbeat REAL,
  wall_s REAL,
  updated REAL
);
CREATE TABLE IF NOT EXISTS eval_jobs (
  hash TEXT PRIMARY KEY,
  run TEXT NOT NULL REFERENCES runs(hash),
  attack TEXT NOT NULL,
  status TEXT NOT NULL DEFAULT 'pending' CHECK (status IN ('pending', 'running', 'done', 'failed')),
  error TEXT,
  owner TEXT,
  heartbeat REAL,
  updated REAL
);
CREATE TABLE IF NOT EXISTS certificates (
  hash TEXT PRIMARY KEY,
  run TEXT NOT NULL REFERENCES runs(hash),
  eps REAL NOT NULL,
  episodes INTEGER NOT NULL,
  status TEXT NOT NULL DEFAULT 'pending' CHECK (status IN ('pending', 'running', 'done', 'failed')),
  error TEXT,
  owner TEXT,
  heartbeat REAL,
  steps INTEGER,
  certified REAL,
  radius TEXT,
  wall_s REAL,
  updated REAL,
  sigma REAL,
  alpha REAL,
  mean REAL,
  certified_return REAL,
  floor_known INTEGER
);
CREATE TABLE IF NOT EXISTS evaluations (
  {EVALUATION_COLUMNS},
  UNIQUE (run, attack, eps, threat, episodes, options)
);
CREATE TABLE IF NOT EXISTS superseded_evaluations (
  {EVALUATION_COLUMNS},
  replaced REAL NOT NULL,
  reason TEXT
);
"""
ADDED_COLUMNS = {"runs": ("curve TEXT",),  # the training evaluations, [[step, mean], ...] (tirl.run.RunDir.curve)
                 "certificates": ("sigma REAL", "alpha REAL", "mean REAL", "certified_return REAL",
                                  "floor_known INTEGER"),  # the smoothed certificate (tirl.smoothing)
                 "evaluations": ("revision INTEGER",),  # the attack's revision (tirl.revisions)
                 "superseded_evaluations": ("reason TEXT",)}  # NULL: a later revision; 'retrained' (Store.retrain)


def owner_id() -> str:
    """This process as a claim owner: host:pid."""
    return f"{socket.gethostname()}:{os.getpid()}"


def process_alive(pid: int) -> bool:
    """Whether pid is a live (not zombie) process on this host."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return True


def claim_live(owner: str | None, heartbeat: float | None, now: float) -> bool:
    """Whether a 'running' claim still belongs to a working process."""
    if owner is None or heartbeat is None or now - heartbeat > STALE_S:
        return False
    host, _, pid = owner.rpartition(":")
    if host != socket.gethostname():
        return True
    return int(pid) != os.getpid() and process_alive(int(pid))


def canonical(obj: Any) -> str:
    """JSON with sorted keys and no spaces: the text stored in keys and hashes."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"))


class Store:
    """The results database at path (created with its schema on first use)."""

    def __init__(self, path: Path | str):
        self.path = Path(path).absolute()
        db = self.connect()
        try:
            db.executescript(SCHEMA)
            if missing_columns(db):
                migrate(db)
        except sqlite3.DatabaseError as e:
            raise UsageError(f"cannot use results database {self.path} ({e}); choose another with --db") from None
        finally:
            db.close()

    def connect(self) -> sqlite3.Connection:
        """A connection in autocommit mode (transactions are explicit), WAL, waiting on locks."""
        if self.path.is_dir():
            raise UsageError(f"results database {self.path} is a directory; give a file with --db")
        try:
            db = sqlite3.connect(self.path, timeout=BUSY_MS / 1000, isolation_level=None)
            db.row_factory = sqlite3.Row
            db.execute(f"PRAGMA busy_timeout = {BUSY_MS}")
            db.execute("PRAGMA journal_mode = WAL")
            db.execute("PRAGMA synchronous = NORMAL")  # WAL stays consistent on a crash; commits skip an fsync
        except sqlite3.DatabaseError as e:
            raise UsageError(f"cannot use results database {self.path} ({e}); choose another with --db") from None
        return db

    @contextmanager
    def transaction(self) -> Iterator[sqlite3.Connection]:
        """One write transaction: taken with BEGIN IMMEDIATE, committed, or rolled back on any error."""
        db = self.connect()
        try:
            db.execute("BEGIN IMMEDIATE")
            yield db
            db.execute("COMMIT")
        except BaseException:
            if db.in_transaction:
                db.execute("ROLLBACK")
            raise
        finally:
            db.close()

    def query(self, sql: str, args: tuple = ()) -> list[dict[str, Any]]:
        """Rows of a read-only query as dicts."""
        db = self.connect()
        try:
            return [dict(row) for row in db.execute(sql, args)]
        except sqlite3.DatabaseError as e:
            raise UsageError(f"cannot read results database {self.path} ({e})") from None
        finally:
            db.close()

    def register_run(self, row: dict[str, Any]) -> str:
        """Add a pending training job unless its hash is known; returns the run directory on record."""
        with self.transaction() as db:
            db.execute("INSERT INTO runs (hash, env, defense, params, seed, config, run_dir, updated) "
                       "VALUES (:hash, :env, :defense, :params, :seed, :config, :run_dir, :updated) "
                       "ON CONFLICT (hash) DO NOTHING", {**row, "updated": time.time()})
            return db.execute("SELECT run_dir FROM runs WHERE hash = ?", (row["hash"],)).fetchone()[0]

    def register_eval_job(self, hash_: str, run: str, attack: str) -> None:
        with self.transaction() as db:
            db.execute("INSERT INTO eval_jobs (hash, run, attack, updated) VALUES (?, ?, ?, ?) "
                       "ON CONFLICT (hash) DO NOTHING", (hash_, run, attack, time.time()))

    def register_certificate(self, hash_: str, run: str, eps: float, episodes: int, sigma: float | None = None,
                             alpha: float | None = None) -> None:
        """A pending certification job: exact (sigma None) or of the policy smoothed by N(0, sigma^2 I)."""
        with self.transaction() as db:
            db.execute("INSERT INTO certificates (hash, run, eps, episodes, sigma, alpha, updated) "
                       "VALUES (?, ?, ?, ?, ?, ?, ?) ON CONFLICT (hash) DO NOTHING",
                       (hash_, run, eps, episodes, sigma, alpha, time.time()))

    def register_denoiser(self, hash_: str, run: str, kind: str) -> None:
        with self.transaction() as db:
            db.execute("INSERT INTO denoisers (hash, run, kind, updated) VALUES (?, ?, ?, ?) "
                       "ON CONFLICT (hash) DO NOTHING", (hash_, run, kind, time.time()))

    def claim(self, table: str, hash_: str, owner: str) -> str:
        """Take a job for owner: CLAIMED, or DONE (nothing to do), or BUSY (a live process holds it)."""
        assert table in JOB_TABLES
        now = time.time()
        with self.transaction() as db:
            row = db.execute(f"SELECT status, owner, heartbeat FROM {table} WHERE hash = ?", (hash_,)).fetchone()
            if row is None:
                raise UsageError(f"job {hash_} is not registered in {self.path}")
            if row["status"] == "done":
                return DONE
            if row["status"] == "running" and claim_live(row["owner"], row["heartbeat"], now):
                return BUSY
            db.execute(f"UPDATE {table} SET status = 'running', owner = ?, heartbeat = ?, error = NULL, "
                       "updated = ? WHERE hash = ?", (owner, now, now, hash_))
        return CLAIMED

    def heartbeat(self, table: str, hash_: str, owner: str) -> None:
        with self.transaction() as db:
            db.execute(f"UPDATE {table} SET heartbeat = ? WHERE hash = ? AND owner = ? AND status = 'running'",
                       (time.time(), hash_, owner))

    def finish(self, table: str, hash_: str, owner: str, error: str | None = None, **facts: Any) -> None:
        """Mark a claimed job done (with facts about it, e.g. steps_per_s) or failed with error."""
        sets = {"status": "failed" if error else "done", "error": error, "updated": time.time(), **facts}
        assignments = ", ".join(f"{k} = :{k}" for k in sets)
        with self.transaction() as db:
            db.execute(f"UPDATE {table} SET {assignments} WHERE hash = :hash AND owner = :owner",
                       {**sets, "hash": hash_, "owner": owner})

    def record_curve(self, hash_: str, curve: list[list[float]]) -> None:
        """Keep a run's training curve in the database, so figures outlive its run directory."""
        with self.transaction() as db:
            db.execute("UPDATE runs SET curve = ? WHERE hash = ?", (json.dumps(curve), hash_))

    def upsert_evaluation(self, row: dict[str, Any]) -> None:
        """Insert or replace one evaluation cell by its unique key; a row it replaces at an older revision of
        its attack is kept, as it was, in superseded_evaluations (the before of a fix's before and after)."""
        values = {k: row[k] for k in EVAL_FIELDS}
        for k in ("returns", "lengths"):
            values[k] = json.dumps(values[k])
        values["updated"] = time.time()
        names = ", ".join(values)
        updates = ", ".join(f"{k} = excluded.{k}" for k in values if k not in EVAL_KEY)
        key = " AND ".join(f"{k} = :{k}" for k in EVAL_KEY)
        with self.transaction() as db:
            db.execute(f"INSERT INTO superseded_evaluations ({names}, replaced) SELECT {names}, :updated "
                       f"FROM evaluations WHERE {key} AND coalesce(revision, 0) < coalesce(:revision, 0)", values)
            db.execute(f"INSERT INTO evaluations ({names}) VALUES ({', '.join(':' + k for k in values)}) "
                       f"ON CONFLICT ({', '.join(EVAL_KEY)}) DO UPDATE SET {updates}", values)

    def evaluation_revisions(self, run: str | None = None) -> dict[tuple, int | None]:
        """(run, attack, eps, threat, episodes, options) -> the attack revision it ran at, for the cells stored
        (of one run, or of all)."""
        where, args = ("WHERE run = ?", (run,)) if run is not None else ("", ())
        rows = self.query(f"SELECT {', '.join(EVAL_KEY)}, revision FROM evaluations {where}", args)
        return {tuple(r[k] for k in EVAL_KEY): r["revision"] for r in rows}

    def retrain(self, hash_: str, run_dir: str) -> int:
        """Set a done run whose directory is gone pending again, to be trained from scratch in run_dir (a new
        sample of the same config and seed): its cells move to superseded_evaluations (reason 'retrained') and
        its denoiser, evaluation and certification jobs are pending again; returns the cells moved."""
        names = ", ".join(EVAL_FIELDS + ("updated",))
        now = time.time()
        with self.transaction() as db:  # the old agent's earlier replaced rows are no before of the new one's
            db.execute("UPDATE superseded_evaluations SET reason = 'retrained' WHERE run = ?", (hash_,))
            db.execute(f"INSERT INTO superseded_evaluations ({names}, replaced, reason) "
                       f"SELECT {names}, ?, 'retrained' FROM evaluations WHERE run = ?", (now, hash_))
            moved = db.execute("DELETE FROM evaluations WHERE run = ?", (hash_,)).rowcount
            db.execute("UPDATE runs SET status = 'pending', owner = NULL, checkpoint = NULL, steps = NULL, "
                       "wall_s = NULL, steps_per_s = NULL, curve = NULL, run_dir = ?, updated = ? "
                       "WHERE hash = ? AND status = 'done'", (run_dir, now, hash_))
            for table in JOB_TABLES[1:]:
                db.execute(f"UPDATE {table} SET status = 'pending', owner = NULL, updated = ? WHERE run = ?",
                           (now, hash_))
        return moved

    def superseded_evaluations(self) -> list[dict[str, Any]]:
        """The rows reruns replaced, oldest first, per-episode lists decoded."""
        rows = self.query("SELECT * FROM superseded_evaluations ORDER BY id")
        for row in rows:
            row["returns"], row["lengths"] = json.loads(row["returns"]), json.loads(row["lengths"])
        return rows

    def reopen(self, table: str, hash_: str) -> None:
        """Set a done job pending again (its cells were superseded and its run can be evaluated anew)."""
        assert table in JOB_TABLES
        with self.transaction() as db:
            db.execute(f"UPDATE {table} SET status = 'pending', owner = NULL, updated = ? "
                       "WHERE hash = ? AND status = 'done'", (time.time(), hash_))

    def runs(self) -> list[dict[str, Any]]:
        return self.query("SELECT * FROM runs ORDER BY hash")

    def denoisers(self) -> list[dict[str, Any]]:
        return self.query("SELECT * FROM denoisers ORDER BY hash")

    def eval_jobs(self) -> list[dict[str, Any]]:
        return self.query("SELECT * FROM eval_jobs ORDER BY hash")

    def certificates(self) -> list[dict[str, Any]]:
        return self.query("SELECT * FROM certificates ORDER BY hash")

    def evaluations(self) -> list[dict[str, Any]]:
        """Every evaluation cell, per-episode lists decoded, in key order."""
        rows = self.query(f"SELECT * FROM evaluations ORDER BY {', '.join(EVAL_KEY)}")
        for row in rows:
            row["returns"], row["lengths"] = json.loads(row["returns"]), json.loads(row["lengths"])
        return rows


def missing_columns(db: sqlite3.Connection) -> list[tuple[str, str]]:
    """(table, column definition) of every ADDED_COLUMNS entry the database lacks."""
    missing = []
    for table, columns in ADDED_COLUMNS.items():
        have = {row[1] for row in db.execute(f"PRAGMA table_info({table})")}
        missing += [(table, column) for column in columns if column.split()[0] not in have]
    return missing


def migrate(db: sqlite3.Connection) -> None:
    """Add the missing columns in one write transaction (looked up again under the lock: another process may
    have just added them)."""
    db.execute("BEGIN IMMEDIATE")
    try:
        for table, column in missing_columns(db):
            db.execute(f"ALTER TABLE {table} ADD COLUMN {column}")
        db.execute("COMMIT")
    except BaseException:
        db.execute("ROLLBACK")
        raise


def open_existing(path: Path | str) -> Store:
    """The database at path, which must exist (reports and status never create one)."""
    if not Path(path).exists():
        raise UsageError(f"no results database at {path}; run `tirl grid run` first or pass --db")
    return Store(path)
