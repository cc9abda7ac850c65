"""Running a grid's plan (tirl.experiments.grid): record its jobs in the results database, run each not yet done
on a backend once its dependencies are, and say where every job stands.

Jobs already done in the database are skipped, so re-running a grid resumes it; cells a later attack fix
supersedes (tirl.revisions) are reopened where their run is at hand.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

from tirl.device import is_cpu
from tirl.experiments.backends import make_backend
from tirl.experiments.grid import (DEFENSE_PARAMS, CertifyJob, DenoiserJob, EvalJob, Log, Plan, TrainGroup, TrainJob,
                                   ensemble_key, superseded_cells)
from tirl.experiments.store import DONE, FAILED, Store, canonical, claim_live


def register(plan: Plan, store: Store) -> None:
    """Record every job in the database (known ones keep their state and run directory)."""
    dirs = {}
    for job in plan.train:
        c = job.config
        params = {k: c[k] for k in DEFENSE_PARAMS[c["defense"]]}
        job.run_dir = store.register_run({"hash": job.hash, "env": c["env_id"], "defense": c["defense"],
                                          "params": json.dumps(params, sort_keys=True), "seed": c["seed"],
                                          "config": canonical(c), "run_dir": job.run_dir})
        dirs[job.hash] = job.run_dir
    for job in [*plan.denoise, *plan.evaluate, *plan.certify]:
        job.run_dir = dirs[job.run]
        if isinstance(job, DenoiserJob):
            store.register_denoiser(job.hash, job.run, job.defense)
        elif isinstance(job, CertifyJob):
            store.register_certificate(job.hash, job.run, job.eps, job.episodes, job.sigma, job.alpha)
        else:
            store.register_eval_job(job.hash, job.run, job.attack)


def record_curves(plan: Plan, store: Store) -> None:
    """Store the training curve of each done run of the plan that has none yet while its evals.jsonl is at hand
    (trained before the database kept curves, or by a runner that predates it)."""
    from tirl.run import RunDir

    done = {r["hash"] for r in store.runs() if r["status"] == "done" and r["curve"] is None}
    for job in plan.train:
        if job.hash in done and (Path(job.run_dir) / "evals.jsonl").exists():
            store.record_curve(job.hash, RunDir(Path(job.run_dir)).curve())


def superseded_in(plan: Plan, revisions: dict[tuple, int | None]) -> dict[str, list[tuple[str, float]]]:
    """Evaluation job hash -> its superseded cells, for the jobs of plan that have any."""
    defenses = {job.hash: job.config["defense"] for job in plan.train}
    found = {job.hash: superseded_cells(job, revisions, defenses[job.run]) for job in plan.evaluate}
    return {h: cells for h, cells in found.items() if cells}


def reopen_superseded(plan: Plan, store: Store, log: Log) -> None:
    """Set pending again every done evaluation job with superseded cells whose run has a checkpoint to evaluate,
    so this run of the grid recomputes them; say how many cannot be (their run directory is gone)."""
    from tirl.run import RunDir

    superseded, states = superseded_in(plan, store.evaluation_revisions()), job_states(store)
    gone = 0
    for job in plan.evaluate:
        stale = superseded.get(job.hash)
        if not stale or states[job.hash]["status"] != "done":
            continue
        if RunDir(Path(job.run_dir)).latest() is None:
            gone += len(stale)
        else:
            store.reopen("eval_jobs", job.hash)
            log(f"{job.label}: {len(stale)} superseded cell{'s' * (len(stale) > 1)}, to be recomputed")
    if gone:
        log(f"{gone} superseded cells cannot be recomputed here: their runs' checkpoints are gone "
            "(--retrain-lost trains those runs again where the plan makes all their results)")


def lost(run_dir: str) -> bool:
    """Whether the directory holds no checkpoint of the run."""
    from tirl.run import RunDir

    return RunDir(Path(run_dir)).latest() is None


def results_outside(plan: Plan, store: Store, run: str) -> int:
    """How many stored results of run (evaluation cells, fitted denoisers, certificates) no job of plan makes:
    retraining the run would set them aside with nothing to redo them."""
    made = {j.key(threat, eps) for j in plan.evaluate if j.run == run for threat, eps in j.cells}
    jobs = {j.hash for j in [*plan.denoise, *plan.certify]}
    others = [r for r in [*store.denoisers(), *store.certificates()] if r["run"] == run and r["status"] == DONE]
    return sum(key not in made for key in store.evaluation_revisions(run)) + sum(r["hash"] not in jobs for r in others)


def retrain_lost(plan: Plan, store: Store, planned: dict[str, str], log: Log) -> None:
    """Train again in the plan's run directory (planned: hash -> it) every done run of the plan whose directory on
    record holds no checkpoint, and all of whose stored results the plan makes again: from scratch, or from the
    newest checkpoint already there (a training of the same config and seed the database lost track of, e.g. cut
    off by a stop); its cells are redone on the new agent, the old ones kept in superseded_evaluations. A run
    with results of other blocks or grids is kept as it is (retraining it would drop those)."""
    states = job_states(store)
    for job in plan.train:
        fresh = planned[job.hash]
        if states[job.hash]["status"] != "done" or not lost(job.run_dir):
            continue
        outside = results_outside(plan, store, job.hash)
        if outside:
            log(f"{job.label}: its run directory is gone, but it is kept as it is: {outside} of its stored results "
                "come from blocks or grids outside this plan, which retraining would drop; name those blocks too "
                "(--block A,B) to train it again")
            continue
        start = "from scratch" if lost(fresh) else "from the checkpoint found there"
        moved = store.retrain(job.hash, fresh)
        log(f"{job.label}: its run directory is gone; to be trained again {start} in {fresh}, its {moved} "
            "stored cells set aside (superseded_evaluations)")
        for dependent in [job, *(j for j in [*plan.denoise, *plan.evaluate, *plan.certify] if j.run == job.hash)]:
            dependent.run_dir = fresh


def job_states(store: Store) -> dict[str, dict[str, Any]]:
    """hash -> runs or eval_jobs row, for every job in the database."""
    return {row["hash"]: row for row in [*store.runs(), *store.denoisers(), *store.eval_jobs(), *store.certificates()]}


PRIORITY = {EvalJob: 0, CertifyJob: 0, DenoiserJob: 1, TrainJob: 2, TrainGroup: 2}  # finish trained runs before training more


def ensembles(jobs: list[TrainJob], workers: int) -> dict[str, str]:
    """hash -> the ensemble each `ensemble: true` training job joins: its partners (tirl.seeds.ensemble_key) and,
    on the CPU, which of `workers` contiguous shares of them in plan order, so the shares fill the workers (there a
    process per core trains faster than one process with all of them: BENCHMARKS.md, the quiet run). Fixed by
    the plan and --workers alone, so a resumed grid forms the same ensembles."""
    partners: dict[str, list[TrainJob]] = {}
    for job in jobs:
        key = ensemble_key(job) if job.ensemble else None
        if key is not None:
            partners.setdefault(key, []).append(job)
    out = {}
    for key, members in partners.items():
        shares = min(workers, len(members)) if is_cpu(members[0].device) else 1
        out |= {j.hash: f"{key}/{i * shares // len(members)}" for i, j in enumerate(members)}
    return out


def group_of(job: TrainJob, todo: dict[str, Any], ensemble: dict[str, str]) -> TrainGroup | TrainJob:
    """Take job and its pending partners of one ensemble out of todo, as one group (or job alone)."""
    key = ensemble.get(job.hash)
    members = [job, *(j for j in todo.values() if j is not job and key is not None and ensemble.get(j.hash) == key)]
    for j in members:
        del todo[j.hash]
    return TrainGroup(tuple(members), job.threads) if len(members) > 1 else job


def run_grid(plan: Plan, store: Store, backend, log: Log, retrain: bool = False) -> dict[str, int]:
    """Run every job not yet done, each once its dependencies are, at most backend.workers at a time and
    evaluations first, so results arrive run by run (retrain: first set lost runs to train again, retrain_lost);
    returns counts by outcome."""
    planned = {job.hash: job.run_dir for job in plan.train}
    register(plan, store)
    record_curves(plan, store)
    if retrain:
        retrain_lost(plan, store, planned, log)
    reopen_superseded(plan, store, log)
    states = job_states(store)
    finished = {h for h, row in states.items() if row["status"] == "done"}
    todo = {j.hash: j for j in plan.jobs if j.hash not in finished}
    ensemble = ensembles(plan.train, backend.workers)
    counts = {"skipped": len(plan.jobs) - len(todo), "done": 0, "failed": 0, "blocked": 0}
    failed: set[str] = set()
    flying: dict[Any, TrainJob | TrainGroup | DenoiserJob | EvalJob | CertifyJob] = {}
    retry_at: dict[str, float] = {}
    while todo or flying:
        now = time.monotonic()
        for h, job in sorted(todo.items(), key=lambda item: PRIORITY[type(item[1])]):
            if h not in todo:  # taken into an ensemble group this round
                continue
            if any(d in failed for d in job.deps):
                del todo[h]
                counts["blocked"] += 1
            elif (all(d in finished for d in job.deps) and retry_at.get(h, 0.0) <= now
                  and len(flying) < backend.workers):
                job = group_of(job, todo, ensemble) if isinstance(job, TrainJob) else todo.pop(h)
                flying[backend.submit(job, str(store.path))] = job
        if not flying:
            time.sleep(0.5)
            continue
        for handle, (outcome, message) in backend.wait(list(flying), timeout=1.0):
            job = flying.pop(handle)
            hashes = [j.hash for j in job.members] if isinstance(job, TrainGroup) else [job.hash]
            if outcome == DONE:
                finished.update(hashes)
                counts["done"] += len(hashes)
                log(f"{job.label}: done{message}")
            elif outcome == FAILED:
                failed.update(hashes)
                counts["failed"] += len(hashes)
                log(f"{job.label}: FAILED: {message}")
            else:  # busy: another live process holds it; look again shortly
                todo[job.hash], retry_at[job.hash] = job, time.monotonic() + 1.0
    return counts


def run_plan(plan: Plan, db: Path | str = "tirl.db", workers: int = 1, backend: str = "local",
             ray_address: str | None = None, log: Log = print, retrain: bool = False) -> dict[str, int]:
    """`tirl grid run`: the plan's jobs not yet done in the database at db, on a backend of `workers` made for them
    (in Python: run_plan(expand("grids/tiny.yaml", "runs/grid"), "tirl.db", workers=2)); retrain: train the plan's
    lost runs again (retrain_lost); counts by outcome."""
    runner = make_backend(backend, workers, ray_address)
    try:
        return run_grid(plan, Store(db), runner, log, retrain)
    finally:
        runner.close()


def job_status(row: dict[str, Any] | None, now: float) -> str:
    """pending, running, done or failed; a 'running' claim of a dead process reads 'running (stale)'."""
    if row is None:
        return "pending"
    if row["status"] == "running" and not claim_live(row["owner"], row["heartbeat"], now):
        return "running (stale: its process is gone; the next run redoes it)"
    return row["status"]


def progress(job: TrainJob) -> str:
    """How far an unfinished training job's run directory got: its newest checkpoint of the step budget and its
    last training evaluation, or nothing before the first checkpoint."""
    from tirl.run import RunDir

    run = RunDir(Path(job.run_dir))
    step, curve = run.latest_step(), run.curve()
    if step is None:
        return ""
    last = f", last evaluation {curve[-1][1]:.1f} at step {curve[-1][0]}" if curve else ""
    return f": checkpoint at step {step} of {job.config['steps']}{last}"


def status_lines(plan: Plan, store: Store | None) -> list[str]:
    """Counts per job kind and status, stored cells, then every job that is not done with its state."""
    states = job_states(store) if store is not None else {}
    stored = store.evaluation_revisions() if store is not None else {}
    now = time.time()
    lines = [f"grid {plan.name}: {len(plan.train)} training jobs, "
             + (f"{len(plan.denoise)} denoiser jobs, " if plan.denoise else "")
             + f"{len(plan.evaluate)} evaluation jobs"
             + (f", {len(plan.certify)} certification jobs" if plan.certify else "")]
    details = []
    kinds = (("training", plan.train), ("denoiser", plan.denoise), ("evaluation", plan.evaluate),
             ("certification", plan.certify))
    for kind, jobs in (k for k in kinds if k[1] or k[0] in ("training", "evaluation")):
        counts = dict.fromkeys(("done", "running", "failed", "pending"), 0)
        for job in jobs:
            state = job_status(states.get(job.hash), now)
            counts[state.split()[0]] += 1
            if state != "done":
                row = states.get(job.hash) or {}
                extra = f": {row['error']}" if state == "failed" else (
                    f" (owner {row['owner']})" if state == "running" else "")
                details.append(f"{state.split()[0]:8} {job.label}{extra}"
                               + (f" [{state}]" if state.startswith("running (") else "")
                               + (progress(job) if isinstance(job, TrainJob) else ""))
        lines.append(f"{kind}: " + ", ".join(f"{v} {k}" for k, v in counts.items()))
    cells = [j.key(t, e) for j in plan.evaluate for t, e in j.cells]
    superseded = sum(map(len, superseded_in(plan, stored).values()))
    lines.append(f"evaluation cells stored: {sum(c in stored for c in cells)} of {len(cells)}"
                 + (f" ({superseded} superseded by a later fix to their attack: tirl.revisions)" if superseded else ""))
    gone = [j.hash for j in plan.train
            if j.hash in states and states[j.hash]["status"] == "done" and lost(states[j.hash]["run_dir"])]
    if gone:
        kept = sum(results_outside(plan, store, h) > 0 for h in gone)
        which = (f"{len(gone) - kept} of them again, and keeps the {kept} whose results other blocks or grids made"
                 if kept else "them again")
        lines.append(f"finished runs whose directories are gone: {len(gone)} (their cells stand; "
                     f"`tirl grid run --retrain-lost` trains {which})")
    return lines + details
