"""What one grid job does, as a plain function of (job spec, database path) that any backend can call.

A job claims its row, keeps a heartbeat while it works, and records its result in one transaction.
Training resumes the run's newest checkpoint; a denoiser job refits from the replay buffer (its file
is written atomically); certification (exact or smoothed) reruns whole; evaluation skips the cells
already stored, so a job killed half-way and run again redoes only what is missing and never stores a
cell twice.
"""

from __future__ import annotations

import contextlib
import json
import threading
import time
from pathlib import Path
from typing import Any

from tirl.experiments.grid import (NATURAL, CertifyJob, DenoiserJob, EvalJob, TrainGroup, TrainJob, config_digest,
                                   superseded_cells)
from tirl.errors import UsageError
from tirl.experiments.store import BUSY, CLAIMED, DONE, FAILED, Store, owner_id

HEARTBEAT_S = 5.0


class Heartbeat:
    """While a job runs: refresh its claim every HEARTBEAT_S, so other runners see it is alive; a beat the
    database refuses (locked past its timeout, or unreadable for a moment) is skipped, not the end of the beats."""

    def __init__(self, store: Store, table: str, hash_: str, owner: str):
        self.store, self.table, self.hash, self.owner = store, table, hash_, owner
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.beat, daemon=True)

    def beat(self) -> None:
        while not self.stop.wait(HEARTBEAT_S):
            with contextlib.suppress(UsageError):
                self.store.heartbeat(self.table, self.hash, self.owner)

    def __enter__(self) -> "Heartbeat":
        self.thread.start()
        return self

    def __exit__(self, *exc: Any) -> None:
        self.stop.set()
        self.thread.join()


def one_line(error: BaseException) -> str:
    text = str(error).strip().splitlines()
    return f"{type(error).__name__}: {text[0][:300] if text else ''}"


TABLES = {TrainJob: "runs", DenoiserJob: "denoisers", EvalJob: "eval_jobs", CertifyJob: "certificates"}


def run_job(job: TrainJob | TrainGroup | DenoiserJob | EvalJob | CertifyJob, db: str) -> tuple[str, str]:
    """Claim, run and record one job: (DONE | FAILED | BUSY, a short message)."""
    import torch

    if isinstance(job, TrainGroup):
        return run_group(job, db)
    store, owner = Store(db), owner_id()
    table = TABLES[type(job)]
    outcome = store.claim(table, job.hash, owner)
    if outcome != CLAIMED:
        return outcome, " (already done)" if outcome == DONE else ""
    torch.set_num_threads(job.threads)
    t0 = time.perf_counter()
    with Heartbeat(store, table, job.hash, owner):
        try:
            work = {TrainJob: train, DenoiserJob: fit_denoiser, CertifyJob: certify}.get(type(job))
            facts = work(job) if work is not None else evaluate(job, store)
        except Exception as e:
            store.finish(table, job.hash, owner, error=one_line(e))
            return FAILED, one_line(e)
    store.finish(table, job.hash, owner, **facts)
    return DONE, f" ({time.perf_counter() - t0:.1f} s)"


def trainer_for(job: TrainJob):
    """The job's run on its device (tirl.device), resumed from its checkpoint or started."""
    from tirl import train as training
    from tirl.device import resolve_device
    from tirl.errors import UsageError
    from tirl.run import RunDir, TrainConfig

    path, where = Path(job.run_dir), resolve_device(job.device)
    if RunDir(path).exists():
        if config_digest(RunDir(path).config().to_json()) != job.hash:
            raise UsageError(f"{path} holds a run with another config than this grid cell")
        return training.resume(path, progress=False, device=where)
    return training.start(TrainConfig.from_json(job.config), path, progress=False, device=where)


def run_facts(trainer, summary: dict[str, Any], started: int) -> dict[str, Any]:
    """A trained run's checkpoint, steps, speed and training curve for the runs table."""
    facts = {"checkpoint": str(trainer.run.latest()), "steps": summary["steps"], "wall_s": summary["wall_s"],
             "curve": json.dumps(trainer.run.curve())}
    if summary["steps"] > started:  # a run finished before a kill keeps the speed it was measured at
        facts["steps_per_s"] = summary["steps_per_s"]
    return facts


def train(job: TrainJob) -> dict[str, Any]:
    """Train (or resume) the run; its facts for the runs table."""
    trainer = trainer_for(job)
    started = trainer.step
    return run_facts(trainer, trainer.train(), started)


def run_group(group: TrainGroup, db: str) -> tuple[str, str]:
    """Claim the group's runs and train the claimed ones together as one batched ensemble (tirl.seeds)
    when they stand at the same step, else one by one; BUSY while another process holds a member."""
    import torch

    from tirl.seeds import SeedEnsemble

    store, owner = Store(db), owner_id()
    outcomes = {j.hash: store.claim("runs", j.hash, owner) for j in group.members}
    claimed = [j for j in group.members if outcomes[j.hash] == CLAIMED]
    if not claimed:
        return (BUSY, "") if BUSY in outcomes.values() else (DONE, " (already done)")
    torch.set_num_threads(group.threads)
    t0 = time.perf_counter()
    with contextlib.ExitStack() as beats:
        for j in claimed:
            beats.enter_context(Heartbeat(store, "runs", j.hash, owner))
        try:
            trainers = [trainer_for(j) for j in claimed]
            started = [t.step for t in trainers]
            if len(trainers) > 1 and len(set(started)) == 1:
                summaries = SeedEnsemble(trainers).train()
            else:
                summaries = [t.train() for t in trainers]
        except Exception as e:
            for j in claimed:
                store.finish("runs", j.hash, owner, error=one_line(e))
            return FAILED, one_line(e)
    for j, t, summary, step in zip(claimed, trainers, summaries, started):
        store.finish("runs", j.hash, owner, **run_facts(t, summary, step))
    if BUSY in outcomes.values():
        return BUSY, ""
    return DONE, f" ({len(claimed)} runs as one ensemble, {time.perf_counter() - t0:.1f} s)"


def fit_denoiser(job: DenoiserJob) -> dict[str, Any]:
    """Train the run's denoiser with the job's settings (unset: the paper's, tirl.denoiser defaults), into the
    file of its variant; its wall time."""
    from tirl.denoiser import DEFENSE_KIND, DenoiserConfig, resolve, train_denoiser, variant

    t0 = time.perf_counter()
    options = json.loads(job.options)
    config = DenoiserConfig(kind=DEFENSE_KIND[job.defense], **options)
    train_denoiser(Path(job.run_dir), config, out=resolve(Path(job.run_dir), variant(job.defense, options)),
                   progress=False)
    return {"wall_s": time.perf_counter() - t0}


def certify(job: CertifyJob) -> dict[str, Any]:
    """The run's certified-step fraction and certified radii at the job's eps, or with sigma its smoothed policy's
    clean mean and certified return (tirl.smoothing), for the certificates table."""
    from tirl.certificates import certify_run
    from tirl.smoothing import certify_smoothed
    from tirl.train import EVAL_SEED

    t0 = time.perf_counter()
    if job.sigma is not None:
        result = certify_smoothed(Path(job.run_dir), job.sigma, job.alpha, job.eps, job.episodes, EVAL_SEED,
                                  job.max_steps)
        return {"mean": result["mean"], "certified_return": result["certified_return"],
                "floor_known": int(result["floor_known"]), "wall_s": time.perf_counter() - t0}
    result = certify_run(Path(job.run_dir), job.eps, job.episodes, EVAL_SEED, job.max_steps)
    return {"steps": result["steps"], "certified": result["certified"], "radius": json.dumps(result["radius"]),
            "wall_s": time.perf_counter() - t0}


def evaluate(job: EvalJob, store: Store) -> dict[str, Any]:
    """Evaluate the cells of job not yet in the database or superseded there (tirl.revisions), storing
    each as soon as it is done."""
    from tirl.revisions import revision
    from tirl.evaluation import EvalSettings, Subject, attacked_arm, load_run, save_arm, validate
    from tirl.run import RunDir

    s = job.settings
    path = Path(job.run_dir)
    defense = s.get("defense")
    stored = store.evaluation_revisions(job.run)
    stale = superseded_cells(job, stored, RunDir(path).config().defense)
    todo = [(t, e) for t, e in job.cells
            if job.key(t, e) not in stored or (t, e) in stale]
    if not todo:
        return {}
    with Subject.open(path, load_run(path, defense), job.episodes, s["seed"]) as subject:
        for threat, eps in todo:
            settings = EvalSettings(attacks=(job.attack,), eps=eps, threats=(threat,), episodes=job.episodes,
                                    seed=s["seed"], defense=defense, options=s["attack_options"],
                                    budget=s["budget"], max_steps=s["max_steps"])
            t0 = time.perf_counter()
            if job.attack == NATURAL:
                arm = subject.natural(settings.max_steps)
                save_arm(path, arm, settings, None)
            else:
                validate(settings)
                arm = attacked_arm(subject, job.attack, threat, eps, settings, None)
            store.upsert_evaluation({
                "run": job.run, "attack": job.attack, "eps": eps, "threat": threat, "episodes": job.episodes,
                "options": job.options, "returns": arm.returns, "lengths": arm.lengths, "mean": arm.mean,
                "action_diff": arm.action_diff, "unchanged": arm.unchanged, "wall_s": arm.wall_s,
                "prepare_s": time.perf_counter() - t0 - arm.wall_s, "revision": revision(job.attack)})
    return {}
