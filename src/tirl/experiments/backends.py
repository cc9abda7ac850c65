"""Where grid jobs run: a local process pool, or Ray tasks (a local Ray instance or a cluster).

Both call the same `tirl.experiments.jobs.run_job(job, db)`, so results do not depend on the
backend. A backend submits a job and returns a handle; `wait` returns (handle, outcome) for the
jobs that finished within the timeout. Jobs write to the database themselves, so with a Ray cluster
the database path must be on a file system every node sees (SQLite's locking needs a local or a
well-behaved shared file system; for many nodes, give each its own --db and merge afterwards).
"""

from __future__ import annotations

import multiprocessing
import os
import threading
import time
from concurrent import futures
from typing import Any, Protocol

from tirl.errors import UsageError
from tirl.experiments.jobs import run_job
from tirl.experiments.store import process_alive

BACKENDS = ("local", "ray")
WATCH_S = 0.5


class Backend(Protocol):
    workers: int  # jobs it runs at once; the scheduler submits no more than that

    def submit(self, job: Any, db: str) -> Any: ...

    def wait(self, handles: list[Any], timeout: float) -> list[tuple[Any, tuple[str, str]]]: ...

    def close(self) -> None: ...


PRELOAD = ["torch", "torch._dynamo", "torch.utils.tensorboard", "mujoco", "tirl.train", "tirl.evaluation",
           "tirl.experiments.jobs"]  # imported once by the fork server, not by every worker


def watch_runner(runner: int) -> None:
    """In a pool worker: exit as soon as the grid runner is gone (killed), so no orphan keeps working."""

    def watch() -> None:
        while process_alive(runner):
            time.sleep(WATCH_S)
        os._exit(1)

    threading.Thread(target=watch, daemon=True).start()


class LocalBackend:
    """A pool of `workers` processes on this machine, forked from a fresh server that imported the job code once."""

    def __init__(self, workers: int = 1):
        self.workers = workers
        context = multiprocessing.get_context("forkserver")
        context.set_forkserver_preload(PRELOAD)
        self.pool = futures.ProcessPoolExecutor(workers, mp_context=context, initializer=watch_runner,
                                                initargs=(os.getpid(),))

    def submit(self, job: Any, db: str) -> futures.Future:
        return self.pool.submit(run_job, job, db)

    def wait(self, handles: list[futures.Future], timeout: float) -> list[tuple[futures.Future, tuple[str, str]]]:
        done, _ = futures.wait(handles, timeout=timeout, return_when=futures.FIRST_COMPLETED)
        try:
            return [(h, h.result()) for h in done]
        except futures.process.BrokenProcessPool:
            raise UsageError("a worker process died (out of memory or killed); run the grid again to resume") from None

    def close(self) -> None:
        self.pool.shutdown(cancel_futures=True)


class RayBackend:
    """Each job one Ray task with one CPU; joins the cluster at address, or starts a local Ray with `workers` CPUs."""

    def __init__(self, workers: int = 1, address: str | None = None):
        self.workers = workers
        try:
            import ray
        except ModuleNotFoundError:
            raise UsageError("--backend ray needs Ray: pip install 'tirl[ray]'") from None
        self.ray = ray
        try:
            if address:
                ray.init(address=address, log_to_driver=False)
            else:
                ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
        except ConnectionError as e:
            raise UsageError(f"cannot join the Ray cluster at {address} ({e})") from None
        self.task = ray.remote(num_cpus=1, max_retries=0)(run_job)

    def submit(self, job: Any, db: str) -> Any:
        return self.task.remote(job, db)

    def wait(self, handles: list[Any], timeout: float) -> list[tuple[Any, tuple[str, str]]]:
        ready, _ = self.ray.wait(handles, num_returns=1, timeout=timeout)
        return [(h, self.ray.get(h)) for h in ready]

    def close(self) -> None:
        self.ray.shutdown()


def make_backend(name: str, workers: int = 1, address: str | None = None) -> Backend:
    """The backend called name (--backend), with --workers and --ray-address."""
    if workers < 1:
        raise UsageError(f"--workers must be >= 1, got {workers}")
    if name == "local":
        if address:
            raise UsageError("--ray-address needs --backend ray")
        return LocalBackend(workers)
    if name == "ray":
        return RayBackend(workers, address)
    raise UsageError(f"unknown --backend {name!r}; valid: {', '.join(BACKENDS)}")
